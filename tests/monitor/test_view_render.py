"""The monitor's view model and rendering on synthetic repc.v1 messages (pure, no Zenoh)."""

from __future__ import annotations

import re

import numpy as np

from repc_companion.monitor.render import render
from repc_companion.monitor.view import MonitorState, fold, percentile
from repc_companion.telemetry import schema

VID = "quad7"


def b(payload) -> bytes:
    return schema.to_json_bytes(payload)


def state(t):
    return schema.state_message(t, pos_ned_m=[1.0, -2.0, -1.5], vel_ned_m_s=[0.1, 1.9, 0.0],
                                cov_diag=[1e-4] * 3 + [np.nan] * 3, vo_quality_pct=73,
                                cov_source="odometry", age_s=0.002,
                                meas_noise_diag=[9e-4] * 3 + [1.0] * 3, meas_noise_source="vo")


def control(t, i, hit=True, cycle_us=1000.0, mode="mission"):
    m = schema.control_message(t, u_ned_m_s2=[0, 0.5, -9.8], controller_index=i if hit else -1,
                               hit=hit, query_us=50.0 + i, cycle_us=cycle_us, mode=mode,
                               thrust_norm=0.61, status="" if hit else "intermediate")
    m["lap"] = 1
    return m


def tube(t):
    dx = np.tile([0.01, 0.01, 0.02, 0.1, 0.1, 0.2], (26, 1)) * np.linspace(1, 3, 26)[:, None]
    return schema.tube_message(t, delta_x=dx, delta_u=np.full((25, 3), 0.3), alpha=0.05)


def db(t, size, rev):
    entries = [schema.db_entry(k, [1, 2], 1.0, 3, 0.0) for k in range(size)]
    return schema.db_message(t, revision=rev, capacity=300, entries=entries)


def flown(n=100) -> MonitorState:
    st = MonitorState(VID, endpoint="peer tcp/127.0.0.1:7447")
    fold(st, ("alive", True, 0.0))
    for k in range(n):
        t = 1.0 + 0.01 * k
        fold(st, ("sample", "state", b(state(t)), t))
        fold(st, ("sample", "control", b(control(t, k % 7, hit=k % 10 != 0,
                                                 cycle_us=1000.0 + k)), t))
        if k % 10 == 0:
            fold(st, ("sample", "tube", b(tube(t)), t))
    fold(st, ("sample", "db", b(db(2.0, 12, 40)), 2.0))
    fold(st, ("sample", "events", b(schema.event_message(
        1.5, kind="takeoff_complete", message="TAKEOFF -> MISSION: mission started")), 1.5))
    return st


def test_fold_collects_the_picture():
    st = flown()
    assert st.alive is True and st.found and st.malformed == 0
    assert st.counts["state"] == 100 and st.counts["control"] == 100
    assert st.control["mode"] == "mission" and st.db["size"] == 12
    assert st.hit_rate() == 0.9 and st.misses_total == 10
    p50, p99 = st.times_us("cycle")
    assert p50 == percentile([1000.0 + k for k in range(100)], 50) == 1049.0
    assert p99 == 1098.0
    assert st.tube["k0"][3] == 0.1 and abs(st.tube["max"][5] - 0.6) < 1e-12
    assert st.state["cov"][3] != st.state["cov"][3]        # null -> NaN


def test_render_shows_mode_estimate_bounds_db_times_events():
    st = flown()
    lines = render(st, now_s=2.1, width=80)
    assert all(len(x) == 80 for x in lines)
    text = "\n".join(lines)
    assert "ALIVE" in text and "malformed 0" in text
    assert "mode      mission" in text and "lap 2" in text
    assert "pos NED +1.000 -2.000 -1.500 m" in text
    assert "1.0e-04 1.0e-04 1.0e-04 m^2" in text and "VO quality 73 %" in text
    assert "noise V   from vo   sigma pos 0.030 0.030 0.030 m   vel 1.000 1.000 1.000 m/s" in text
    assert "tube k=0  pos 0.010 0.010 0.020 m   vel 0.100 0.100 0.200 m/s" in text
    assert "alpha 0.05" in text and "N 25" in text
    assert "database  size 12 / 300  rev 40" in text
    assert "hit rate  90.0 %" in text
    assert "cycle us  p50 1049  p99 1098" in text
    assert "takeoff_complete" in text
    assert "last rx   state 110 ms  control 110 ms" in text      # ages of the last messages
    assert "state 2.0 s!" in "\n".join(render(st, now_s=4.0))     # stale: marked
    wide = render(st, now_s=2.1, width=120)
    assert all(len(x) == 120 for x in wide)


def test_quality_is_shown_with_mavlink_meanings():
    from repc_companion.monitor.render import _quality

    assert [_quality(q) for q in (None, -1, 0, 1, 100)] == [
        "-", "failed/none", "unknown", "1 %", "100 %"]


def test_intermediate_controller_and_miss_are_shown():
    st = MonitorState(VID)
    fold(st, ("sample", "control", b(control(1.0, 0, hit=False)), 1.0))
    text = "\n".join(render(st, 1.0))
    assert "MISS   index intermediate (-1)" in text and "status intermediate" in text


def test_malformed_payloads_are_counted_never_raised():
    st = MonitorState(VID)
    bad = [
        ("sample", "state", b"\xff\xfe not json", 0.0),
        ("sample", "state", b"[1, 2, 3]", 0.0),
        ("sample", "state", b'{"schema": "repc.v0", "type": "state"}', 0.0),
        ("sample", "control", b(state(0.0)), 0.0),                  # wrong type for the key
        ("sample", "control", b'{"schema":"repc.v1","type":"control","controller_index":"x"}',
         0.0),
        ("sample", "state", b'{"schema":"repc.v1","type":"state","pos_ned_m":[1,2]}', 0.0),
        ("sample", "tube", b'{"schema":"repc.v1","type":"tube","delta_x":7}', 0.0),
        ("sample", "db", b'{"schema":"repc.v1","type":"db","size":"many"}', 0.0),
        ("snapshot", b"{broken", None, 0.0),
        ("what", 1),
        None,
    ]
    for item in bad:
        fold(st, item)
    assert st.malformed == len(bad)
    assert st.malformed_by["state"] == 4 and st.control is None and st.state is None
    lines = render(st, 1.0)
    assert f"malformed {len(bad)}" in "\n".join(lines)
    # Unknown keys under the vehicle are ignored, not malformed.
    fold(st, ("sample", "debug/x", b(state(0.0)), 0.0))
    assert st.malformed == len(bad)


def test_daemon_lost_when_the_token_is_dropped_and_searching_before():
    st = MonitorState(VID)
    assert "SEARCHING" in render(st, 0.0)[1]
    fold(st, ("alive", True, 1.0))
    assert "ALIVE for 500 ms" in render(st, 1.5)[1]
    fold(st, ("alive", False, 2.0))
    lines = render(st, 3.0)
    assert "LOST for 1.0 s" in lines[1]
    assert any("daemon LOST" in x for x in lines)
    fold(st, ("alive", True, 4.0))
    assert "ALIVE" in render(st, 4.0)[1]


def test_snapshot_answer_and_error():
    st = MonitorState(VID)
    fold(st, ("snapshot", None, '{"error":"no snapshot yet"}', 1.0))
    assert "no snapshot yet" in "\n".join(render(st, 1.0))
    snap = schema.db_message(1.0, revision=5, capacity=300, entries=[
        schema.db_entry(0, [1], 1.0, 0, 0.0)], kind="db_snapshot")
    fold(st, ("snapshot", b(snap), None, 2.0))
    text = "\n".join(render(st, 2.0))
    assert "snapshot 1 entries rev 5" in text
    assert "database  size 1 / 300  rev 5" in text    # db is on change only: snapshot until then


def test_recent_events_fill_in_what_a_late_monitor_missed_once_each_in_order():
    ev = [schema.event_message(float(t), kind=k, message=k) for t, k in
          enumerate(["startup", "armed", "takeoff_complete", "mission_finished", "done"])]
    st = MonitorState(VID)
    st.events = type(st.events)(maxlen=4)
    fold(st, ("sample", "events", b(ev[3]), 10.0))      # joined late: only the last two live
    fold(st, ("sample", "events", b(ev[4]), 11.0))
    fold(st, ("recent_events", b(schema.events_recent_message(ev[:4])), None, 11.5))
    assert [e["kind"] for e in st.events] == ["armed", "takeoff_complete",
                                              "mission_finished", "done"]
    assert st.malformed == 0
    fold(st, ("recent_events", None, "no reply", 12.0))  # an older daemon: nothing changes
    fold(st, ("recent_events", b(schema.events_recent_message([])), None, 12.0))
    assert len(st.events) == 4 and st.malformed == 0
    fold(st, ("recent_events", b(ev[0]), None, 13.0))     # not an events_recent: counted
    assert st.malformed == 1 and len(st.events) == 4


def _noise_event(t, source, message=None):
    data = {"source": source, "changes": 0}
    if message is not None:
        data["message"] = message
    return schema.event_message(t, kind="noise_source", message=f"V from {source}",
                                severity="info" if source == "vo" else "warning", data=data)


def _noise_from(st, now_s=3.0):
    """Where the noise V line says V comes from (the field after "from", up to the next)."""
    line = next(x for x in render(st, now_s, width=120) if x.startswith("noise V"))
    return re.search(r"   from (.+?)   sigma", line).group(1)


def test_noise_line_names_the_source_message_from_the_newest_noise_event():
    st = flown()
    assert _noise_from(st) == "vo"          # no noise_source event seen yet
    fold(st, ("sample", "events", b(_noise_event(2.0, "vo", "VISION_POSITION_ESTIMATE")), 2.0))
    assert _noise_from(st) == "vo (VISION_POSITION_ESTIMATE)"
    # an older event answered by events/recent does not replace the newer live one
    fold(st, ("recent_events", b(schema.events_recent_message(
        [_noise_event(1.2, "vo", "ODOMETRY")])), None, 2.1))
    assert _noise_from(st) == "vo (VISION_POSITION_ESTIMATE)"
    # pushed out of the six events shown by later ones, it still names the message
    for k in range(8):
        fold(st, ("sample", "events", b(schema.event_message(
            2.2 + 0.01 * k, kind="warning", message=f"w{k}")), 2.2))
    assert all(e["kind"] != "noise_source" for e in st.events)
    assert _noise_from(st) == "vo (VISION_POSITION_ESTIMATE)"
    # V left the source: the cycle's own source rules, with no stale message beside it
    fold(st, ("sample", "events", b(_noise_event(2.5, "autopilot")), 2.5))
    fold(st, ("sample", "state", b(schema.state_message(
        2.6, pos_ned_m=[0, 0, -1], vel_ned_m_s=[0, 0, 0], cov_diag=[1e-4] * 6, vo_quality_pct=0,
        meas_noise_diag=[1e-4] * 6, meas_noise_source="autopilot")), 2.6))
    assert _noise_from(st) == "autopilot"
    # back on the source, named by a late monitor's events/recent answer
    late = MonitorState(VID)
    fold(late, ("recent_events", b(schema.events_recent_message(
        [_noise_event(1.2, "autopilot"), _noise_event(4.0, "vo", "ODOMETRY")])), None, 5.0))
    fold(late, ("sample", "state", b(state(5.0)), 5.0))
    assert _noise_from(late, 5.0) == "vo (ODOMETRY)"
    assert late.malformed == 0 and st.malformed == 0


def _tracking(t, mode="mission", ref=(1.3, -2.4, -1.5), **kw):
    m = schema.control_message(t, u_ned_m_s2=[0, 0, -9.8], controller_index=3, hit=True,
                               query_us=40.0, cycle_us=900.0, mode=mode,
                               setpoint_pos_ned_m=list(ref),
                               setpoint_vel_ned_m_s=[0.0, 2.0, 0.0], **kw)
    return ("sample", "control", b(m), t)


def _line(st, now_s, start, width=120):
    return next(x for x in render(st, now_s, width) if x.startswith(start)).rstrip()


def test_reference_line_shows_the_tracking_error_the_failsafe_judges():
    st = flown(5)
    text = "\n".join(render(st, 1.1, width=120))
    assert "reference error - m   pos NED - - - m   vel - - - m/s" in text   # none sent here
    fold(st, ("sample", "state", b(state(2.0)), 2.0))
    fold(st, _tracking(2.0))
    assert _line(st, 2.0, "reference") == (
        "reference error 0.500 m   pos NED +1.300 -2.400 -1.500 m   "
        "vel +0.00 +2.00 +0.00 m/s")                 # the state is at (1.0, -2.0, -1.5)


def test_an_old_control_message_is_stale_and_gives_no_tracking_error():
    st = flown(5)
    fold(st, ("sample", "state", b(state(2.0)), 2.0))
    fold(st, _tracking(2.0))
    assert "STALE" not in "\n".join(render(st, 2.4, width=120))
    # Landed: the daemon stops sending control, keeps sending state (the estimate moves on)
    for k in range(300):
        t = 2.01 + 0.01 * k
        fold(st, ("sample", "state", b(schema.state_message(
            t, pos_ned_m=[0.0, 0.0, 0.0], vel_ned_m_s=[0, 0, 0], cov_diag=[1e-4] * 6,
            vo_quality_pct=0)), t))
    for start in ("mode", "control", "reference"):
        assert _line(st, 5.0, start).startswith(f"{start:9s} STALE 3.0 s   "), start
    assert "error - m" in _line(st, 5.0, "reference")       # not old reference vs new estimate
    # Fresh, but in a mode no failsafe judges the error in (landing, hold, ...): none shown
    fold(st, _tracking(5.0, mode="landing"))
    assert "STALE" not in _line(st, 5.0, "mode") and "error - m" in _line(st, 5.0, "reference")
    fold(st, _tracking(5.0, mode="takeoff"))
    assert "error 3.114 m" in _line(st, 5.0, "reference")   # |(1.3, -2.4, -1.5)|
    assert "error - m" in _line(st, 5.6, "reference")          # both stale again


def _crowded() -> MonitorState:
    """The reviewer's screen: long status, W too small, far reference, a long event."""
    st = flown()
    m = control(2.0, 3)
    m.update(status="tightened_empty", lap=2, model_error_ratio=[0.4, 1.9, 0.3],
             setpoint_pos_ned_m=[10.5, -13.0, -10.0], setpoint_vel_ned_m_s=[0.0, 0.0, 0.0])
    fold(st, ("sample", "control", b(m), 2.0))
    fold(st, ("sample", "events", b(schema.event_message(
        2.0, kind="process_noise_exceeded", severity="warning", message="model error 1.90 "
        "times what W expects on east: raise it (repc-companion fit-process-noise 12.5)")), 2.0))
    return st


def test_no_value_is_cut_at_80_columns_or_less_the_key_ones_come_first():
    st = _crowded()
    whole = render(st, 2.1, width=400)
    assert max(len(x.rstrip()) for x in whole) > 80           # it does not fit in 80
    for width in (80, 60, 40):
        lines = render(st, 2.1, width)
        assert all(len(x) == width for x in lines)
        # every word and number of the unbounded screen is there, whole (wrapped, not cut)
        assert sorted(" ".join(lines).split()) == sorted(" ".join(whole).split()), width
    lines = render(st, 2.1, 80)
    assert "W TOO SMALL" in _line(st, 2.1, "mode", 80)        # first lines: the key values
    assert "error 16.837 m" in _line(st, 2.1, "reference", 80)
    assert _line(st, 2.1, "noise V", 80).startswith("noise V   from vo   ")
    i = next(k for k, x in enumerate(lines) if x.startswith("mode"))
    assert lines[i + 1].strip() == "model err/W 0.40 1.90 0.30"   # continued, label column


def test_a_short_terminal_gets_a_screen_no_taller_keeping_the_newest_events():
    st = _crowded()
    for k in range(4):
        fold(st, ("sample", "events", b(schema.event_message(
            2.0 + k, kind="tick", message=f"newest {k}")), 2.0))
    full = render(st, 2.1, 80)
    assert len(full) > 24 and full[-1].strip().endswith("newest 3")
    for width, height in ((80, 24), (60, 20), (40, 12)):
        lines = render(st, 2.1, width, height)
        assert len(lines) <= height and all(len(x) == width for x in lines), (width, height)
    lines = render(st, 2.1, 80, 24)
    assert len(lines) == 24 and lines[-1].strip().endswith("newest 3")
    assert re.match(r"events \(last 6: [1-5] off screen\)$",
                    next(x for x in lines if x.startswith("events")).rstrip())
    assert render(st, 2.1, 80, 5)[1].startswith("daemon    ALIVE")   # the top is what stays


def test_mode_line_shows_the_model_error_against_w_within_80_columns():
    st = flown(5)
    assert _line(st, 1.1, "mode", 80).endswith("lap 2   model err/W - - -")   # warming up
    for ratio, want in (([0.41, 0.62, 0.3], "lap 2   model err/W 0.41 0.62 0.30"),
                        ([1.9, 0.62, 0.3], "lap 2   W TOO SMALL   model err/W 1.90 0.62 0.30"),
                        ([np.nan, 1.3, 0.3], "lap 2   W TOO SMALL   model err/W - 1.30 0.30")):
        m = control(2.0, 3)
        m["model_error_ratio"] = ratio
        fold(st, ("sample", "control", b(m), 2.0))
        assert _line(st, 2.0, "mode", 80).endswith(want)


def _event(t, kind):
    return schema.event_message(t, kind=kind, message=kind)


def test_a_restarted_daemon_replaces_the_old_ones_clock_database_totals_and_events():
    st = flown()                                   # the old daemon: clock at 2 s, db 12 rev 40
    for k in range(6):
        fold(st, ("sample", "events", b(_event(1.9 + 0.01 * k, f"old{k}")), 1.9))
    assert st.hits_total == 90 and st.db["size"] == 12
    fold(st, ("alive", False, 3.0))                                       # it stops
    assert "LOST" in render(st, 3.1)[1] and st.db is not None   # the last picture is kept
    fold(st, ("alive", True, 4.0))                                        # a new one
    new = [_event(0.0, "startup"), _event(0.0, "log_rotated")]    # before it saw the autopilot
    for e in new:
        fold(st, ("sample", "events", b(e), 4.1))
    fold(st, ("recent_events", b(schema.events_recent_message(new)), None, 4.2))
    assert [e["kind"] for e in st.events] == ["startup", "log_rotated"]
    assert st.daemon_t_s == 0.0 and st.db is None and st.snapshot is None
    assert st.hits_total == st.misses_total == 0 and not st.cycles and st.control is None
    text = "\n".join(render(st, 4.3))
    assert "t 0.00 s" in text and "database  size - (no db message yet)" in text
    assert "hits 0  misses 0" in text and "old" not in text
    assert st.counts["state"] == 100 and st.malformed == 0       # the monitor's own counts
    assert st.restarts == 1                  # the command asks its snapshot and events again


def test_a_daemon_clock_that_goes_back_is_a_new_daemon_even_without_a_token_change():
    st = flown()
    fold(st, ("sample", "events", b(_event(0.0, "startup")), 3.0))      # its token never went
    assert [e["kind"] for e in st.events] == ["startup"]
    assert st.db is None and st.daemon_t_s == 0.0 and not st.cycles and st.restarts == 1
    fold(st, ("sample", "state", b(state(120.0)), 3.1))           # then the autopilot's clock
    fold(st, ("alive", True, 3.2))
    assert st.restarts == 1 and st.daemon_t_s == 120.0


def test_events_history_then_the_live_ones_it_lacks_in_arrival_order():
    st = MonitorState(VID)
    a, s0, s1, late = (_event(7.0, "armed"), _event(0.0, "startup"), _event(0.0, "log_rotated"),
                       _event(9.0, "takeoff"))
    fold(st, ("sample", "events", b(a), 1.0))              # live before the answer
    fold(st, ("sample", "events", b(late), 1.1))           # published after it answered
    fold(st, ("recent_events", b(schema.events_recent_message([s0, s1, a])), None, 1.2))
    assert [e["kind"] for e in st.events] == ["startup", "log_rotated", "armed", "takeoff"]
    assert st.restarts == 0
