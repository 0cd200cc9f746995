"""Stopping while the vehicle is commanded (SIGTERM: systemd stop, a crash of the unit's
watchdog): the hand-back is resent until the autopilot acknowledges it, with the hover
setpoint streamed meanwhile, and the event says whether it was acknowledged. Before, one
command and three setpoints were sent and "handed back" was reported whatever happened."""

from __future__ import annotations

import itertools
import time

from ._fake_px4 import airborne

MAV_CMD_NAV_LAND = 21        # the tests' daemon hands back with LAND (handback_mode land)


def _shutdown_event(d) -> dict:
    events = [e for e in d.events() if e["kind"] == "shutdown" and "handed back" in
              e["message"]]
    assert len(events) == 1, [e["message"] for e in d.events() if e["kind"] == "shutdown"]
    return events[0]


def _land_requests(ap, since: float) -> list:
    return ap.commands(MAV_CMD_NAV_LAND, since=since)


def test_the_hand_back_at_shutdown_is_acknowledged(tmp_path):
    with airborne(tmp_path) as (ap, d):
        t_stop = time.monotonic()
        assert d.stop() == 0, d.output()[-2000:]
    assert len(_land_requests(ap, t_stop)) == 1
    event = _shutdown_event(d)
    assert event["severity"] == "warning"
    assert event["message"] == ("stopping in TAKEOFF: vehicle handed back (land): "
                                "acknowledged")


def test_an_unanswered_hand_back_is_resent_and_reported(tmp_path):
    with airborne(tmp_path) as (ap, d):
        ap.ignore_commands.add(MAV_CMD_NAV_LAND)
        t_stop = time.monotonic()
        d.stop()
        t_end = time.monotonic()
    requests = _land_requests(ap, t_stop)
    assert 5 <= len(requests) <= 7, len(requests)            # every 0.5 s for 3 s
    # the hover setpoint streamed all along (no offboard-loss failsafe before the 3 s)
    stamps = [t for t, _m in ap.setpoints(since=t_stop)]
    assert stamps and stamps[-1] - stamps[0] > 2.5, len(stamps)
    assert max(b - a for a, b in itertools.pairwise(stamps)) < 0.3
    assert t_end - t_stop < 8.0
    event = _shutdown_event(d)
    assert event["severity"] == "critical"
    assert event["message"] == ("stopping in TAKEOFF: vehicle handed back (land): NOT "
                                "acknowledged within 3 s: the autopilot's offboard-loss "
                                "failsafe applies")
