"""The preflight verdicts (pure): each names what it saw and, when it is not right, the fix."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link import codec
from repc_companion.link.covariance import CovarianceInfo
from repc_companion.service import preflight as pf

_OK = CovarianceInfo(True, True, True)


def odometry(**fields) -> codec.Odometry:
    """A hovering state with a usable covariance (2 cm, 5 cm/s), ``fields`` replaced."""
    base = codec.Odometry(
        time_usec=1, frame_id=1, child_frame_id=1, pos_ned_m=np.array([0.1, -0.2, -1.0]),
        q_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), vel_ned_m_s=np.zeros(3), rates_frd_rad_s=np.zeros(3),
        pose_cov=np.eye(6) * 0.02 ** 2, pose_cov_info=_OK, vel_cov=np.eye(6) * 0.05 ** 2,
        vel_cov_info=_OK, reset_counter=0, quality_pct=100, estimator_type=0)
    return dataclasses.replace(base, **fields)


def test_overall_and_exit_code_take_the_worst_verdict():
    ok, warn, bad = (pf.Check("a", v, "") for v in (pf.PASS, pf.WARN, pf.FAIL))
    assert pf.overall([]) == pf.PASS and pf.exit_code([]) == 0
    assert pf.overall([ok, warn]) == pf.WARN and pf.exit_code([ok, warn]) == 0
    assert pf.overall([warn, bad, ok]) == pf.FAIL and pf.exit_code([bad]) == 1


def test_render_lists_every_check_and_the_verdict():
    checks = [pf.Check("link", pf.PASS, "udpin open"), pf.Check("state stream", pf.WARN, "slow")]
    text = pf.render(checks, "header")
    lines = text.splitlines()
    assert lines[0] == "header"
    assert lines[1].split() == ["pass", "link", "udpin", "open"]
    assert lines[2].split() == ["warn", "state", "stream", "slow"]
    assert lines[-1] == "ready to fly (1 warning)"
    failed = pf.render([*checks, pf.Check("autopilot", pf.FAIL, "none")], "h")
    assert failed.splitlines()[-1] == "NOT ready to fly: 1 check failed (1 warning)"


def test_autopilot_missing_or_of_the_other_flavour_fails():
    none = pf.check_autopilot(None, "px4", 5.0)
    assert none.verdict == pf.FAIL and "no autopilot heartbeat in 5 s" in none.message
    assert "nothing received: wiring, baud rate" in none.message
    other = pf.check_autopilot("ardupilot", "px4", 5.0, 1, False, "STABILIZE")
    assert other.verdict == pf.FAIL
    assert "supervisor.autopilot is px4" in other.message and "STABILIZE" in other.message
    ok = pf.check_autopilot("px4", "px4", 5.0, 1, True, "POSCTL")
    assert ok.verdict == pf.PASS and "ARMED" in ok.message and "POSCTL" in ok.message


def test_no_heartbeat_hints_from_the_link_counters():
    hint = pf.no_heartbeat_hint
    assert hint({"received": 0}).startswith("nothing received")
    assert hint({"received": 40, "decoded": 0, "dropped_malformed": 40}).startswith(
        "40 malformed frames and nothing readable: a wrong baud rate")
    assert "link.signing_key is set" in hint({"received": 9, "unsigned_refused": 9})
    assert "wrong signature" in hint({"received": 9, "bad_signature": 2})
    assert hint({"received": 12, "decoded": 12}).startswith("12 messages received, none")


def test_parameters_follow_the_supervisors_judgement_and_policy():
    bad = pf.check_params("require", "ardupilot", {"GUID_OPTIONS": 0})
    assert [c.verdict for c in bad] == [pf.FAIL]
    assert "set GUID_OPTIONS to 8" in bad[0].message
    good = pf.check_params("warn", "ardupilot", {"GUID_OPTIONS": 8})
    assert [c.verdict for c in good] == [pf.PASS]
    # a wrong value fails with `warn` too (the daemon refuses it there as well)
    assert pf.check_params("warn", "ardupilot", {"GUID_OPTIONS": 1})[0].verdict == pf.FAIL
    silent = {"COM_OF_LOSS_T": None}
    assert pf.check_params("require", "px4", silent)[0].verdict == pf.FAIL
    assert pf.check_params("warn", "px4", silent)[0].verdict == pf.WARN
    slow = pf.check_params("require", "px4", {"COM_OF_LOSS_T": 5.0})
    assert [c.verdict for c in slow] == [pf.PASS, pf.WARN]
    assert "COM_OF_LOSS_T = 5 s" in slow[1].message
    assert pf.check_params("off", "px4", None)[0].verdict == pf.WARN
    assert pf.check_params("require", "px4", None)[0].verdict == pf.FAIL


def test_stream_stats_of_a_regular_stream_with_one_gap():
    t = [k * 0.01 for k in range(100)] + [1.3]
    s = pf.stream_stats(t)
    assert s.count == 101 and math.isclose(s.span_s, 1.3)
    assert math.isclose(s.max_gap_s, 1.3 - 0.99)
    assert math.isclose(s.rate_hz, 100 / 1.3)
    assert pf.stream_stats([]).rate_hz == 0.0 and pf.stream_stats([1.0]).count == 1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 100.0), min_size=2, max_size=50))
def test_stream_stats_rate_and_gap_agree_with_numpy(ts):
    t = sorted(ts)
    s = pf.stream_stats(t)
    assert s.max_gap_s == max(np.diff(t))
    if min(np.diff(ts)) < 0:
        assert pf.stream_stats(ts).max_gap_s == min(np.diff(ts))
    if t[-1] > t[0]:
        assert math.isclose(s.rate_hz, (len(t) - 1) / (t[-1] - t[0]))


def _stream(rate_hz: float, n: int, gap_at: int | None = None, gap_s: float = 0.0):
    t, now = [], 0.0
    for k in range(n):
        now += 1.0 / rate_hz + (gap_s if k == gap_at else 0.0)
        t.append(now)
    return pf.stream_stats(t)


def test_state_stream_verdicts():
    kw = dict(window_s=2.0, rate_hz=100.0, state_timeout_s=0.2, gap_clock="wall",
              interval_ack="accepted")
    regular = _stream(100.0, 200)
    ok = pf.check_state_stream("ODOMETRY", regular, regular, **kw)
    assert ok.verdict == pf.PASS
    assert ok.message.startswith("ODOMETRY 100.0 Hz over 2.0 s (time stamps), largest gap 10 ms "
                                 "(wall clock; SET_MESSAGE_INTERVAL 100 Hz accepted)")
    slow = pf.check_state_stream("ODOMETRY", _stream(30.0, 60), _stream(30.0, 60), **kw)
    assert slow.verdict == pf.WARN and "below the requested 100 Hz" in slow.message
    late = _stream(100.0, 200, 50, 0.5)
    gap = pf.check_state_stream("ODOMETRY", regular, late, **kw)
    assert gap.verdict == pf.FAIL and "supervisor.state_timeout_s 0.2 s" in gap.message
    # a lockstep plant (heartbeat_clock autopilot): the gaps are on its stamps
    lock = dict(kw, gap_clock="autopilot")
    assert pf.check_state_stream("ODOMETRY", regular, late, **lock).verdict == pf.PASS
    back = pf.stream_stats([0.0, 0.01, 0.005, 0.02])
    assert back.max_gap_s < 0
    w = pf.check_state_stream("ODOMETRY", back, regular, **kw)
    assert w.verdict == pf.WARN and "time stamps do not increase" in w.message
    assert "(arrivals)" in w.message
    none = pf.check_state_stream("ODOMETRY", pf.stream_stats([]), pf.stream_stats([]), **kw,
                                 link_error="decode ODOMETRY: frame ENU refused")
    assert none.verdict == pf.FAIL and "0 ODOMETRY from the autopilot in 2 s" in none.message
    assert "frame ENU refused" in none.message


def test_estimate_verdicts():
    odom = odometry()
    ok = pf.check_estimate(odom, (0, 0), "odometry")
    assert ok.verdict == pf.PASS
    assert "[+0.10, -0.20, -1.00] m, sigma pos 0.020 m / vel 0.050 m/s" in ok.message
    assert pf.check_estimate(None, None, "odometry").verdict == pf.FAIL
    nan = odometry(pos_ned_m=np.array([np.nan, 0.0, 0.0]))
    assert pf.check_estimate(nan, None, "odometry").verdict == pf.FAIL
    unknown = CovarianceInfo(False, False, False, "unknown: first element NaN")
    no_cov = odometry(pose_cov=None, pose_cov_info=unknown)
    w = pf.check_estimate(no_cov, None, "odometry")
    assert w.verdict == pf.WARN and "unknown: first element NaN" in w.message
    assert "conservative bound" in w.message
    reset = pf.check_estimate(odom, (2, 3), "odometry")
    assert reset.verdict == pf.WARN and "reset_counter 2 -> 3" in reset.message
    no_q = odometry(q_wxyz=np.full(4, np.nan))
    assert pf.check_estimate(no_q, None, "odometry").verdict == pf.WARN


def test_noise_source_verdicts():
    V = np.diag([0.03 ** 2] * 3 + [1.0] * 3)
    seen = pf.check_noise_source(197, 1, "ODOMETRY", V, "covariance", "worst", 2.0)
    assert seen.verdict == pf.PASS
    assert "sigma pos 0.030 m (covariance), vel 1.000 m/s (worst)" in seen.message
    missing = pf.check_noise_source(197, 1, "", V, "covariance", "covariance", 2.0)
    assert missing.verdict == pf.WARN and "link.vo_component_id" in missing.message
    none = pf.check_noise_source(0, None, "", V, "covariance", "covariance", 2.0)
    assert none.verdict == pf.PASS and "vo_component_id 0" in none.message


def test_machine_verdicts():
    k = pf.check_kernels({"control": "", "link": ""})
    assert k.verdict == pf.PASS and "control, link" in k.message
    k = pf.check_kernels({"control": "", "link": "REPC_LINK_KERNELS=numpy"})
    assert k.verdict == pf.WARN and "link: REPC_LINK_KERNELS=numpy" in k.message
    d = pf.check_directory("flight log", "log.path", "/x/f.mcap", "", 10 * 2**20, 2**28)
    assert d.verdict == pf.WARN and "only 10 MiB free" in d.message
    d = pf.check_directory("flight log", "log.path", "/x/f.mcap", "/x is not writable", None)
    assert d.verdict == pf.FAIL and d.message == "log.path /x/f.mcap: /x is not writable"
    db = pf.check_database("/s/db.json", "", None, "/s/db.json: written for another layout")
    assert db.verdict == pf.WARN and "move it aside" in db.message
    assert pf.check_database("/s/db.json", "", 12, "").message == "/s/db.json: 12 experience " \
        "entries load"
    assert pf.check_database("/s/db.json", "no", None, "").verdict == pf.FAIL
    t = pf.check_telemetry(True, "client", ["tcp/10.0.0.1:7447"], "degraded", "no router")
    assert t.verdict == pf.WARN and "no router" in t.message
    assert pf.check_telemetry(True, "peer", ["tcp/127.0.0.1:7447"], "up", "").verdict == pf.PASS
    assert pf.check_telemetry(False, "peer", [], "disabled", "").verdict == pf.PASS


def test_start_verdicts():
    auto = pf.check_start("auto", False)
    assert auto.verdict == pf.WARN and "set on_arm on a vehicle" in auto.message
    assert pf.check_start("on_arm", False).verdict == pf.PASS
    armed = pf.check_start("on_arm", True)
    assert armed.verdict == pf.WARN and "will not take it over" in armed.message


def test_takeoff_verdicts():
    from repc_companion.service.cycle import takeoff_refusal

    ok = pf.check_takeoff(takeoff_refusal(-1.0, 0.02), -1.0, 0.02)
    assert ok.verdict == pf.PASS and ok.message == (
        "climb 1.02 m from z = +0.02 m to the mission's start at z = -1.00 m")
    bad = pf.check_takeoff(takeoff_refusal(-1.0, -1.05), -1.0, -1.05)
    assert bad.verdict == pf.FAIL and bad.message.startswith(
        "the daemon would refuse to fly (takeoff_refused): the mission starts at z = -1.00 m")
    assert "estimate z = -1.05 m" in bad.message
    assert takeoff_refusal(0.0, -0.0001).endswith("estimate z = 0.00 m: check the mission "
                                                  "against the estimator's origin")


def test_round_trip_verdicts():
    ok = pf.check_round_trip([0.002, 0.004])
    assert ok.verdict == pf.PASS and ok.message == ("command -> COMMAND_ACK 2.0 ms, worst 4.0 ms "
                                                    "(2 commands)")
    slow = pf.check_round_trip([0.002, 0.080])
    assert slow.verdict == pf.WARN and "telemetry radio" in slow.message
    assert pf.check_round_trip([]).verdict == pf.WARN


def test_ack_text():
    assert pf.ack_text(None) == "not answered"
    assert pf.ack_text(0) == "accepted"
    assert pf.ack_text(3) == "rejected (unsupported)"
    assert pf.ack_text(42) == "rejected (MAV_RESULT 42)"
