"""A daemon killed in flight (SIGKILL: no shutdown, no summary) keeps its flight log up to
about a flush period before the kill, and the restart that systemd makes keeps it beside the
new one instead of truncating it."""

from __future__ import annotations

import time

from repc_companion.telemetry.mcap_log import LogFile, read_channels

from ._fake_px4 import airborne

FLUSH_S = 1.0      # log.flush_period_s (the default)


def test_killed_in_flight_the_log_survives_and_the_restart_keeps_it(tmp_path):
    with airborne(tmp_path, name="flight", settle_s=3.0) as (ap, first):
        t_kill = time.monotonic() - ap.t0        # on the autopilot's clock (ODOMETRY time)
        first.proc.kill()
        first.proc.wait(10)
    assert first.proc.returncode == -9
    log = LogFile(first.log_path)
    assert log.truncated, "a killed daemon cannot have finished its log"
    control = read_channels(first.log_path)["repc/svc1/control"]
    last_t = control[-1]["t_s"]
    print(f"\nkilled at t = {t_kill:.2f} s; the log holds {len(control)} control cycles, "
          f"the last at t = {last_t:.2f} s ({t_kill - last_t:.2f} s lost; "
          f"flush period {FLUSH_S} s)")
    # Everything up to about one flush period (plus the writer's wake-up) before the kill.
    assert last_t > t_kill - 2 * FLUSH_S - 0.5
    assert len(control) > 100 and [m["mode"] for m in control].count("takeoff") > 50
    assert len(ap.setpoints()) >= len([m for m in control if m["mode"] == "takeoff"])

    with airborne(tmp_path, name="flight", settle_s=0.5) as (_ap, second):
        pass                                         # the same log.path, as systemd restarts
    assert second.proc.returncode == 0, second.output()[-2000:]
    earlier = sorted(tmp_path.glob("flight-2*.mcap"))
    assert len(earlier) == 1
    assert read_channels(earlier[0])["repc/svc1/control"] == control   # kept, unchanged
    assert LogFile(earlier[0]).truncated
    assert not LogFile(second.log_path).truncated                       # closed at exit
    ev = second.events()
    rotated = [e for e in ev if e["kind"] == "log_rotated"]
    assert len(rotated) == 1 and str(earlier[0]) in rotated[0]["message"]
    assert ev[0]["kind"] == "startup"
