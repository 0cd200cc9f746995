"""Issue 5 failsafe acceptance: the real daemon process against a scripted autopilot.

The autopilot (``_fake_px4.FakePX4``) is a pymavlink peer on loopback that this test drives
directly: it stops ODOMETRY, changes the mode as a pilot would, sends NaN/garbage covariances
and garbage bytes, and records every message the daemon sends with its arrival time.
"""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np
import pytest

from repc_companion.config import build_settings, merge

from ._daemon import BASE, Daemon, free_port
from ._fake_px4 import NAN_COV, POSCTL, FakePX4, airborne, diag_cov

MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176


def kinds(events) -> list[str]:
    return [e["kind"] for e in events]


def _handback_requests(ap, mode, since):
    if mode == "land":
        return ap.commands(MAV_CMD_NAV_LAND, since=since)
    # PX4 AUTO.LOITER: DO_SET_MODE(custom, main 4, sub 3)
    return [(t, m) for t, m in ap.commands(MAV_CMD_DO_SET_MODE, since=since)
            if (m.param2, m.param3) == (4.0, 3.0)]


@pytest.mark.parametrize("handback", ["land", "hold"])
def test_state_loss_hands_back_within_the_configured_bound(tmp_path, handback):
    sup = {"state_timeout_s": 0.2, "stale_hold_s": 0.5, "handback_mode": handback}
    bound = sup["state_timeout_s"] + sup["stale_hold_s"]
    hover = build_settings(merge(BASE, {"supervisor": sup})).vehicle_params.hover_throttle
    with airborne(tmp_path, {"supervisor": sup}) as (ap, d):
        ap.stream_odometry = False
        time.sleep(0.02)
        t_last = ap.odometry_sent[-1]
        land = ap.wait(lambda: _handback_requests(ap, handback, t_last), 3.0)
        assert land, f"no hand-back ({handback}) after the state stopped"
        t_land = land[0][0]
        delay = t_land - t_last
        print(f"\nlast ODOMETRY -> {handback} request: {delay * 1e3:.1f} ms (bound "
              f"state_timeout_s + stale_hold_s = {bound * 1e3:.0f} ms)")
        # Not before the bound (no premature hand-back), and within it plus scheduling slack.
        assert bound - 0.02 <= delay <= bound + 0.15
        # Meanwhile (HOLD) the daemon streamed a level hover setpoint, not the controller's:
        # from the first one on (within state_timeout_s and scheduling slack: a controller
        # setpoint computed before may arrive late on a loaded machine), nothing else.
        def level_hover(m) -> bool:                               # level, yaw 0, hover thrust
            return (m.q[0] == pytest.approx(1.0, abs=1e-6)
                    and m.thrust == pytest.approx(hover, abs=1e-6))

        after = [(t, m) for t, m in ap.setpoints() if t_last < t < t_land]
        first = next((i for i, (_t, m) in enumerate(after) if level_hover(m)), None)
        assert first is not None, "no level hover setpoint before the hand-back"
        assert after[first][0] <= t_last + sup["state_timeout_s"] + 0.15
        hold = [m for _t, m in after[first:]]
        assert len(hold) > 20
        assert all(map(level_hover, hold)), [m.thrust for m in hold if not level_hover(m)]
        # The autopilot acknowledged the request and switched mode: commanding stops.
        time.sleep(0.3)
        late = ap.setpoints(since=t_land + 0.05)
        assert late == [], f"{len(late)} setpoints after the hand-back was acknowledged"
        assert d.alive()
    assert d.proc.returncode == 0
    ev = kinds(d.events())
    for k in ("state_stale", "hold_timeout", "handback_complete"):
        assert k in ev, ev


def test_mode_changed_externally_stops_commanding_within_one_cycle(tmp_path):
    with airborne(tmp_path) as (ap, d):
        n_before = len(ap.setpoints())
        t_sw = ap.set_mode(POSCTL)            # the pilot takes over
        time.sleep(0.5)
        after = [t - t_sw for t, _m in ap.setpoints(since=t_sw)]
        print(f"\nsetpoints before the switch {n_before}, after it: "
              f"{[round(x * 1e3, 1) for x in after]} ms")
        # At most the one already computed when the heartbeat arrived: commanding stops
        # within one cycle. Counted, not timed (a loaded host may delay that one's arrival;
        # its delay is printed above). The reader runs before the next cycle's timer, so a
        # stall of the daemon cannot add a second one.
        assert len(after) <= 1
        assert d.alive()
        # A pilot take-over is not a hand-back: no LAND/HOLD request, not even at shutdown.
        rc = d.stop()
        assert ap.commands(MAV_CMD_NAV_LAND, since=t_sw) == []
        assert [m for _t, m in ap.commands(MAV_CMD_DO_SET_MODE, since=t_sw)] == []
    assert rc == 0
    assert "pilot_took_over" in kinds(d.events())


def test_disarmed_in_flight_stops_commanding_within_one_cycle(tmp_path):
    """A kill switch (or the autopilot's auto-disarm) in OFFBOARD: the mode stays, the
    heartbeat says disarmed. Nothing more is commanded: no setpoint, no hand-back."""
    with airborne(tmp_path) as (ap, d):
        ap.armed = False
        t_kill = ap.set_mode(ap.custom_mode)      # the disarmed heartbeat, sent at once
        # The fake vehicle never left the ground: disarmed and landed, the flight is done and
        # the daemon exits on its own (loop.exit_when_done), handing nothing back.
        rc = d.wait(15.0)
        after = ap.setpoints(since=t_kill)
        assert len(after) <= 1, [round((t - t_kill) * 1e3, 1) for t, _m in after]
        assert ap.commands(MAV_CMD_NAV_LAND, since=t_kill) == []
        assert ap.commands(MAV_CMD_DO_SET_MODE, since=t_kill) == []
    assert rc == 0, d.output()[-2000:]
    summary = d.summary()
    assert summary["state"] == "done"
    assert summary["stop_reason"].startswith("disarmed_in_flight: ")
    ev = [e for e in d.events() if e["kind"] == "disarmed_in_flight"]
    assert len(ev) == 1 and ev[0]["severity"] == "critical"


def test_mode_changed_externally_lockstep_no_setpoint_answers_the_next_state(tmp_path):
    """Lockstep (loop.trigger: state): every ODOMETRY sent after the mode-change heartbeat is
    answered by a non-commanding tick, never by an attitude/thrust setpoint.

    The switch comes with no sample outstanding, and strict lockstep follows it (no re-send
    after 50 ms without an answer): with several samples outstanding (a loaded host), a late
    answer to one sent before the switch would arrive after the first one sent after it and
    say nothing about what the daemon knew."""
    with airborne(tmp_path, lockstep=True) as (ap, d):
        assert len(ap.setpoints()) > 20
        ap.stream_odometry = False
        time.sleep(0.1)                 # every sample answered (under the 0.25 s fallback)
        t_sw = ap.set_mode(POSCTL)
        ap.lockstep_timeout_s = 5.0
        ap.stream_odometry = True
        time.sleep(0.4)
        first_after = next(t for t in ap.odometry_sent if t > t_sw)
        commanding = ap.setpoints(since=first_after)
        ticks = [m for t, m in ap.of_type("SET_ATTITUDE_TARGET", since=first_after)
                 if m.type_mask & 128]
        print(f"\nafter the switch: {len(commanding)} setpoints, {len(ticks)} lockstep ticks")
        assert commanding == []
        assert len(ticks) > 10          # still answering each state (a lockstep plant advances)
    assert "pilot_took_over" in kinds(d.events())


def _bad_covariances():
    good = diag_cov([1e-4] * 6)
    neg = diag_cov([-1e-2] + [1e-4] * 5)
    inf = diag_cov([math.inf] + [1e-4] * 5)
    non_psd = list(good)
    non_psd[1] = 5.0                     # off-diagonal far beyond sqrt(var_x var_y)
    nan_off = [math.nan if i not in (0, 6, 11, 15, 18, 20) else 1e-4 for i in range(21)]
    return {"nan": NAN_COV, "negative": neg, "inf": inf, "non_psd": non_psd,
            "nan_off_diagonal_px4": nan_off}


def test_nan_and_garbage_covariance_no_crash_event_published(tmp_path):
    with airborne(tmp_path) as (ap, d):
        good_pose, good_vel = list(ap.pose_cov), list(ap.vel_cov)
        counts = {}
        for name, cov in _bad_covariances().items():
            t0 = time.monotonic()
            ap.pose_cov = cov
            ap.vel_cov = cov if name != "non_psd" else good_vel
            time.sleep(0.3)
            ap.pose_cov, ap.vel_cov = good_pose, good_vel
            time.sleep(0.25)
            sps = ap.setpoints(since=t0)
            counts[name] = len(sps)
            assert d.alive(), f"daemon died on {name} covariance:\n{d.output()[-2000:]}"
            assert all(math.isfinite(m.thrust) and np.isfinite(m.q).all() for _t, m in sps)
        # Garbage on the wire too: random datagrams are counted and dropped.
        rng = np.random.default_rng(5)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(50):
                s.sendto(rng.bytes(int(rng.integers(1, 300))), ("127.0.0.1", d.port))
        time.sleep(0.2)
        assert d.alive()
        print(f"\nsetpoints per 0.55 s window: {counts}")
        # Kept flying (streaming at ~100 Hz) through every bad covariance.
        assert all(n > 25 for n in counts.values()), counts
        rc = d.stop()
    assert rc == 0
    ev = d.events()
    invalid = [e for e in ev if e["kind"] == "covariance_invalid"]
    print(f"covariance events: {len(invalid)} invalid, "
          f"{kinds(ev).count('covariance_valid')} valid again")
    # One per onset (warning_interval_s 0.1 s < the 0.55 s between onsets): nan, negative,
    # inf, non-PSD. The PX4 style (NaN off-diagonals, finite diagonal) is a valid covariance.
    assert len(invalid) == 4, [e["message"] for e in invalid]
    assert kinds(ev).count("covariance_valid") == 4
    states = d.channel("state")
    assert any(s["cov_diag"] is None or s["cov_diag"][0] is None for s in states)
    assert d.summary()["link"]["dropped_malformed"] > 0


def _cycle_stats(tmp_path, name, telemetry, seconds):
    with airborne(tmp_path, {"telemetry": telemetry}, name=name, settle_s=seconds) as (_ap, d):
        pass
    s = d.summary()
    return s["cycle_us"], s["telemetry"]["state"], s["deadline_misses"], kinds(d.events())


def test_zenoh_unreachable_control_timing_unchanged(tmp_path):
    unused = free_port(socket.SOCK_STREAM)
    normal, st_n, dm_n, ev_n = _cycle_stats(tmp_path, "normal", {"mode": "peer"}, 2.0)
    away, st_a, dm_a, ev_a = _cycle_stats(
        tmp_path, "unreachable",
        {"mode": "client", "listen_endpoints": [],
         "connect_endpoints": [f"tcp/127.0.0.1:{unused}"]}, 2.0)
    print(f"\ncycle_us normal (zenoh {st_n}): {normal}, deadline misses {dm_n}"
          f"\ncycle_us router unreachable (zenoh {st_a}): {away}, deadline misses {dm_a}")
    assert st_n == "up"
    assert st_a == "degraded"          # really unreachable, not silently connected
    assert "telemetry_degraded" in ev_a and "telemetry_degraded" not in ev_n
    assert normal["count"] > 150 and away["count"] > 150
    # Generous: a loaded 2-core VM; the point is "not slowed by a dead endpoint".
    assert away["p50"] <= 2.0 * normal["p50"] + 300.0


def test_corrupt_database_is_moved_aside_and_the_flight_still_flies(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    db = state / "experience_db.json"
    db.write_text('{"version": 1, "entries": [garbage')
    with airborne(tmp_path) as (ap, d):
        assert len(ap.setpoints()) > 20
    assert d.proc.returncode == 0
    start = next(e for e in d.events() if e["kind"] == "startup")
    print(f"\nstartup event: {start['message']}")
    aside = list(state.glob("experience_db.json.rejected-*"))
    assert len(aside) == 1
    assert aside[0].read_text() == '{"version": 1, "entries": [garbage'
    assert str(aside[0]) in start["message"] and "started empty" in start["message"]
    assert db.exists() and db.read_text() != aside[0].read_text()   # a fresh save
    assert os.path.getsize(db) > 0


def test_autopilot_of_the_other_flavour_is_never_commanded(tmp_path):
    """Configured for ArduPilot, talking to PX4: PX4's mode numbers are not ArduCopter's (the
    OFFBOARD request, DO_SET_MODE 6, is ArduCopter RTL), so the daemon must not command it."""
    d = Daemon(tmp_path, {"supervisor": {"autopilot": "ardupilot", "prestream_s": 0.5}})
    ap = FakePX4(d.port).start()
    try:
        d.start()
        assert ap.wait(lambda: ap.of_type("HEARTBEAT"), 10.0), d.output()[-2000:]
        time.sleep(3.0)                       # > prestream_s + arming: it would have started
        assert d.alive()
        assert ap.of_type("COMMAND_LONG") == [] or all(
            m.command == 511 for _t, m in ap.of_type("COMMAND_LONG"))   # message interval only
        assert ap.setpoints() == []
        assert not ap.armed
        rc = d.stop()
    finally:
        d.stop()
        ap.close()
    assert rc == 0
    ev = [e for e in d.events() if e["kind"] == "autopilot_mismatch"]
    assert len(ev) == 1 and "'px4'" in ev[0]["message"], kinds(d.events())


def test_a_vehicle_that_does_not_follow_is_handed_back(tmp_path):
    """The fake vehicle stays on the ground while the take-off reference climbs (as a wrong
    hover throttle or a dead motor would leave it): once the estimate is farther than
    supervisor.tracking_error_max_m from the reference for tracking_lost_s, LAND is asked."""
    sup = {"tracking_error_max_m": 0.4, "tracking_lost_s": 0.3, "handback_mode": "land"}
    with airborne(tmp_path, {"supervisor": sup}, settle_s=0.0) as (ap, d):
        land = ap.wait(lambda: ap.commands(MAV_CMD_NAV_LAND), 10.0)
        assert land, d.output()[-2000:]
        assert d.alive()
    ev = d.events()
    lost = [e for e in ev if e["kind"] == "tracking_lost"]
    assert len(lost) == 1 and lost[0]["severity"] == "critical", [e["kind"] for e in ev]
    assert "m from the reference (limit 0.4 m)" in lost[0]["message"]
    assert "TAKEOFF" in lost[0]["message"] and "handing back (land)" in lost[0]["message"]
    # The error that tripped it is what the log shows: reference 0.4 m or more above the
    # vehicle (which never left z = 0) for 0.3 s before the request.
    ctl = [m for m in d.channel("control") if m["mode"] == "takeoff"]
    above = [m["t_s"] for m in ctl if -m["setpoint_pos_ned_m"][2] > 0.4]
    assert above and lost[0]["t_s"] - above[0] == pytest.approx(0.3, abs=0.05)
    assert d.summary()["tracking_error_max_m"] > 0.4
