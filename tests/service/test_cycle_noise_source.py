"""The measurement noise V of the belief propagation comes from the position source's own
report (VIO / mocap component: ODOMETRY, or VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE)
when the link has a fresh one, else from the autopilot's covariance (DESIGN.md 2.3; the paper
broadcasts the sensor's variance to Robust EPC)."""

from __future__ import annotations

import math

import numpy as np

from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.service.cycle import CycleInputs
from repc_companion.service.supervisor import Decision, Setpoint, State

from .test_cycle_reference import _cycle

NAN3 = (math.nan,) * 3


def _tri(var6):
    m = np.diag(var6)
    return tuple(m[i, j] for i in range(6) for j in range(i, 6))


def _autopilot(k):
    """The autopilot's ODOMETRY: the EKF posterior (4 mm, 6 mm/s)."""
    return codec.odometry_from_fields(
        10_000 * k, 1, 1, (0.0, -1.8, -1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.5, 0.0),
        (0.0, 0.0, 0.0), _tri([0.004 ** 2] * 3 + [1e-4] * 3),
        _tri([0.006 ** 2] * 3 + [1e-4] * 3), 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0,
        src_system=1, src_component=1)


def _mocap(k, sigma_m):
    """Motion capture's own ODOMETRY: position with its variance, no velocity."""
    return codec.odometry_from_fields(
        10_000 * k, 1, 1, (0.0, -1.8, -1.0), (1.0, 0.0, 0.0, 0.0), NAN3, NAN3,
        _tri([sigma_m ** 2] * 3 + [1e-4] * 3), (math.nan,) * 21, 0,
        mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100, src_system=1, src_component=197)


def _mission_cycle(tmp_path):
    """A cycle held in MISSION that records the V each controller step is given."""
    cyc = _cycle(tmp_path)
    cyc._ground_z = 0.0
    seen = []
    step = cyc.ctrl.step
    cyc.ctrl.step = lambda est, *a, **kw: seen.append(est.meas_cov) or step(est, *a, **kw)
    cyc.sup.update = lambda now, inp: Decision(state=State.MISSION,
                                               setpoint=Setpoint.CONTROLLER, command=None,
                                               events=())
    cyc.sup._state = State.MISSION
    return cyc, seen


def test_v_from_the_source_when_fresh_else_from_the_autopilot(tmp_path):
    cyc, seen = _mission_cycle(tmp_path)
    noise = cyc.s.noise
    results, states = [], []
    for k, vo in enumerate([_mocap(0, 0.0301), _mocap(1, 0.0301), None, None,
                            _mocap(4, 0.002)]):
        out = cyc.run(0.01 * k, CycleInputs(odometry=_autopilot(k), odometry_age_s=0.001,
                                            vo=vo))
        assert out.setpoint is not None
        results.append(out.result)
        cyc.after_send()
        states.append((cyc.noise_source, out.state))
    best_p, best_v = noise.sigma_pos_best_m ** 2, noise.sigma_vel_best_m_s ** 2
    worst_v = noise.sigma_vel_worst_m_s ** 2
    # the source: its position variance (above the floor), velocity unmeasured (worst)
    np.testing.assert_allclose(np.diag(seen[0]), [0.0301 ** 2] * 3 + [worst_v] * 3)
    # the autopilot's posterior (4 mm, 6 mm/s), floored
    np.testing.assert_allclose(np.diag(seen[2]), [max(0.004 ** 2, best_p)] * 3
                               + [max(0.006 ** 2, best_v)] * 3)
    # the source's 2 mm, floored
    np.testing.assert_allclose(np.diag(seen[4]), [max(0.002 ** 2, best_p)] * 3
                               + [worst_v] * 3)
    assert [s for s, _ in states] == ["vo", "vo", "autopilot", "autopilot", "vo"]
    st = states[0][1]
    assert st["meas_noise_source"] == "vo" and st["vo_quality_pct"] == 100
    np.testing.assert_allclose(st["meas_noise_diag"], np.diag(seen[0]))
    assert states[2][1]["vo_quality_pct"] == 0           # the autopilot's (PX4: unset)
    # an unmeasured velocity widens the tube: the velocity bound deep in the horizon
    # grows against the autopilot-covariance cycle
    assert results[0].delta_x[-1, 3] > 1.1 * results[2].delta_x[-1, 3]


def test_v_from_an_ardupilot_style_vision_report(tmp_path):
    """VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE (ArduPilot VIO bridges): their
    covariances are V; telemetry says the source and its quality (none in these messages)."""
    from repc_companion.link.position_source import vision_report

    cyc, seen = _mission_cycle(tmp_path)
    pos = codec.vision_position_from_fields(
        0, (0.0, -1.8, -1.0), (0.0, 0.0, 0.0), _tri([0.03 ** 2] * 3 + [1e-3] * 3), 0, 1, 197)
    speed = codec.vision_speed_from_fields(
        0, (0.0, 0.5, 0.0), np.diag([0.1 ** 2] * 3).ravel().tolist(), 0, 1, 197)
    out = cyc.run(0.0, CycleInputs(odometry=_autopilot(0), odometry_age_s=0.001,
                                   vo=vision_report(pos, speed)))
    assert out.setpoint is not None and cyc.noise_source == "vo"
    np.testing.assert_allclose(np.diag(seen[0]), [0.03 ** 2] * 3 + [0.1 ** 2] * 3, rtol=1e-6)
    cyc.after_send()
    assert out.state["meas_noise_source"] == "vo" and out.state["vo_quality_pct"] == 0
