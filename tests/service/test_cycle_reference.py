"""ControlCycle's reference for the lag model: [p, v] from the mission, and for the thrust-
acceleration states the input that holds it, hover plus the learned compensation u_c (the
DARE terminal weight weights those states; tests/adaptation/test_closed_loop.py shows the
offset a hover-only reference leaves); along a curve, the path's acceleration fed forward
(input reference and lag states)."""

from __future__ import annotations

import numpy as np

from repc_companion.config import build_settings
from repc_companion.demo.run import demo_config
from repc_companion.service.cycle import ControlCycle
from repc_companion.vehicle.constants import GRAVITY_M_S2


def _cycle(tmp_path) -> ControlCycle:
    cfg = demo_config("crosswind_linear", "robust-epc", 14550, 17447, tmp_path, False, "px4",
                      {})
    return ControlCycle(build_settings(cfg))


def test_lag_states_reference_the_compensated_hover(tmp_path):
    cyc = _cycle(tmp_path)
    assert cyc.ctrl.model.n == 9 and cyc.ctrl.s.terminal == "dare"
    x = np.zeros(9)
    x[:3] = [0.1, -1.8, -1.0]
    u_c = np.array([-1.9, 0.05, 0.2])
    ref, u_ff = cyc._reference(None, x, u_c)
    assert u_ff is None                       # holding a position: no feed-forward
    np.testing.assert_allclose(ref[:, 6:9], np.tile([-1.9, 0.05, -GRAVITY_M_S2 + 0.2],
                                                    (ref.shape[0], 1)))
    np.testing.assert_array_equal(ref[:, :3], np.tile(x[:3], (ref.shape[0], 1)))


def test_no_or_non_finite_compensation_leaves_hover(tmp_path):
    cyc = _cycle(tmp_path)
    x = np.zeros(9)
    for u_c in (None, np.array([np.nan, 0.0, 0.0])):
        ref, _u_ff = cyc._reference(None, x, u_c)
        np.testing.assert_array_equal(ref[:, 6:9],
                                      np.tile([0.0, 0.0, -GRAVITY_M_S2], (ref.shape[0], 1)))


def test_a_circle_feeds_its_centripetal_acceleration_forward(tmp_path):
    """fan_wind_circle: r = 1.5 m at 2 m/s. Past the ramp the input reference is hover plus
    the centripetal acceleration v^2 / r towards the centre plus the drag of the reference
    velocity; the lag states reference the same one stage later, plus u_c."""
    cfg = demo_config("fan_wind_circle", "robust-epc", 14550, 17447, tmp_path, False, "px4",
                      {})
    cyc = ControlCycle(build_settings(cfg))
    x = np.zeros(9)
    x[:3] = [1.5, 0.0, 0.0]                   # on the ground below the circle's start
    cyc._start_mission(x)
    t = cyc.takeoff_s + 3.0                   # well inside the first lap (ramp 1 s)
    u_c = np.array([0.3, -0.2, 0.1])
    ref, u_ff = cyc._reference(t, x, u_c)
    N = cyc.ctrl.s.horizon
    assert ref.shape == (N, 9) and u_ff.shape == (N, 3)
    rows = cyc.mission.horizon(t - cyc.dt_s, cyc.dt_s, N + 1)
    np.testing.assert_allclose(ref[:, :6], rows[1:] + np.r_[cyc.offset_ned_m, np.zeros(3)])
    centre = np.array([0.0, 0.0])
    pos, vel = rows[:-1, :2], rows[:-1, 3:5]
    drag = cyc.ctrl.model.drag_per_s
    inward = (centre - pos) / np.linalg.norm(centre - pos, axis=1)[:, None]
    expect = 2.0 ** 2 / 1.5 * inward + drag * vel
    np.testing.assert_allclose(u_ff[:, :2], expect, atol=0.05)   # the discrete step's error
    np.testing.assert_allclose(u_ff[:, 2], -GRAVITY_M_S2, atol=1e-9)
    np.testing.assert_allclose(ref[:-1, 6:9], u_ff[1:] + u_c)
    np.testing.assert_allclose(ref[-1, 6:9], u_ff[-1] + u_c)


def test_the_learners_learn_only_while_the_vehicle_flies_our_setpoints(tmp_path):
    """TAKEOFF and MISSION feed the learner; LANDING (the controller holds the end point
    until the autopilot's LAND takes over, which the 1 Hz heartbeat may show a second late)
    does not."""
    from repc_companion.link import codec
    from repc_companion.service.cycle import CycleInputs
    from repc_companion.service.supervisor import Decision, Setpoint, State

    cyc = _cycle(tmp_path)
    learned = []
    cyc.adapt.observe = lambda *a: learned.append(a)
    cyc._ground_z = 0.0
    tri = np.full(21, np.nan)
    tri[[0, 6, 11, 15, 18, 20]] = 1e-4
    states = [State.MISSION] * 3 + [State.LANDING] * 3 + [State.TAKEOFF] * 2
    counts = []
    for k, state in enumerate(states):
        odom = codec.odometry_from_fields(
            1000 * k, 1, 1, (0.0, 0.01 * k, -2.0), (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0),
            (0.0, 0.0, 0.0), tuple(tri), tuple(tri), 0, 0, 100)
        cyc.sup.update = lambda now, inp, state=state: Decision(
            state=state, setpoint=Setpoint.CONTROLLER, command=None, events=())
        cyc.sup._state = state      # already there: no take-off leg is planned here
        out = cyc.run(0.01 * k, CycleInputs(odometry=odom, odometry_age_s=0.001))
        assert out.setpoint is not None
        cyc.after_send()
        counts.append(len(learned))
    # the first cycle has no previous transition; LANDING adds nothing; TAKEOFF learns again
    assert counts == [0, 1, 2, 2, 2, 2, 3, 4]


def test_cycles_one_period_apart_use_the_reference_formed_after_the_send(tmp_path):
    """The mission horizon and learned correction of the next cycle are formed after the
    send for a mission time one period later. A loop whose clock is on that grid (state
    samples' time; the deadline in deadline mode, service.app._now) uses them; a clock that
    is off it by the start's lateness recomputes both on the latency path."""
    from repc_companion.link import codec
    from repc_companion.service.cycle import CycleInputs
    from repc_companion.service.supervisor import Decision, Setpoint, State

    def fly(jitter_s):
        cyc = _cycle(tmp_path)
        cyc._ground_z = 0.0
        cyc._start_mission(np.zeros(9))          # from the ground at the origin
        rows = []
        real = cyc._mission_rows
        cyc._mission_rows = lambda t: rows.append(t) or real(t)
        tri = np.full(21, np.nan)
        tri[[0, 6, 11, 15, 18, 20]] = 1e-4
        t0 = cyc.takeoff_s + 1.0
        per_cycle = []
        for k in range(12):
            t = t0 + k * cyc.dt_s + (jitter_s if k % 2 else 0.0)
            odom = codec.odometry_from_fields(
                int(1e6 * t), 1, 1, (0.0, -1.8, -1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.5, 0.0),
                (0.0, 0.0, 0.0), tuple(tri), tuple(tri), 0, 0, 100)
            cyc.sup.update = lambda now, inp, t=t: Decision(
                state=State.MISSION, setpoint=Setpoint.CONTROLLER, command=None, events=(),
                mission_t_s=t)
            cyc.sup._state = State.MISSION
            n0 = len(rows)
            assert cyc.run(t, CycleInputs(odometry=odom, odometry_age_s=0.001)).setpoint
            per_cycle.append(len(rows) - n0)       # on the latency path
            cyc.after_send()
        return per_cycle[1:]

    assert fly(0.0) == [0] * 11                    # on the grid: formed after the send
    assert fly(0.0007) == [1] * 11                 # 0.7 ms off it every other cycle


def test_the_lag_state_and_the_learners_take_the_command_the_limits_let_through(tmp_path):
    """A command the input box allows but the tilt cone does not (a box corner): the
    setpoint flies it tilt-clamped, and the lag filter, the learners' previous input and the
    look-ahead take that realized vector, not the request (which overstated the thrust by
    1.5 m/s^2 upward and 0.74 m/s^2 per horizontal axis)."""
    import dataclasses

    from repc_companion.link import codec
    from repc_companion.service.cycle import CycleInputs
    from repc_companion.service.supervisor import Decision, Setpoint, State
    from repc_companion.vehicle.attitude import thrust_vector_to_setpoint

    cyc = _cycle(tmp_path)
    _lo, hi = cyc.params.input_bounds_ned_m_s2()
    corner = np.array([hi[0], hi[1], -GRAVITY_M_S2])
    expected = thrust_vector_to_setpoint(corner, cyc.yaw, cyc.params, cyc.curve)
    assert expected.tilt_clamped
    step = cyc.ctrl.step
    cyc.ctrl.step = lambda *a: dataclasses.replace(step(*a), u_applied=corner.copy())
    cyc.sup.update = lambda now, inp: Decision(state=State.MISSION,
                                               setpoint=Setpoint.CONTROLLER, command=None,
                                               events=())
    cyc.sup._state = State.MISSION
    tri = np.full(21, np.nan)
    tri[[0, 6, 11, 15, 18, 20]] = 1e-4
    odom = codec.odometry_from_fields(1000, 1, 1, (0.0, 0.0, -2.0), (1.0, 0.0, 0.0, 0.0),
                                      (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), tuple(tri), tuple(tri),
                                      0, 0, 100)
    out = cyc.run(0.0, CycleInputs(odometry=odom, odometry_age_s=0.001))
    np.testing.assert_array_equal(np.asarray(out.setpoint[0]), expected.q_wxyz)
    np.testing.assert_array_equal(cyc._u_prev, expected.u_applied_ned_m_s2)
    np.testing.assert_array_equal(cyc._u_filter, expected.u_applied_ned_m_s2)
    np.testing.assert_array_equal(cyc._look[1], expected.u_applied_ned_m_s2)
    assert np.linalg.norm(cyc._u_prev) < np.linalg.norm(corner) - 1.0


def test_the_correction_filter_steps_once_a_cycle_whether_the_look_ahead_is_used_or_not(
        tmp_path):
    """after_send forms the next cycle's correction at the predicted state; the next cycle
    uses it when its mission time is on the grid, and recomputes it otherwise (sample
    jitter, a fallback cycle, no mission). Either way the low-pass filter steps once a cycle:
    before, the look-ahead stepped it too, so off the grid (a real vehicle's samples) the
    2 Hz cutoff acted as 4 Hz. A constant learner output c: after K cycles the filter is
    c (1 - (1 - a)^K) in every case."""
    from repc_companion.link import codec
    from repc_companion.service.cycle import CycleInputs
    from repc_companion.service.supervisor import Decision, Setpoint, State

    tri = np.full(21, np.nan)
    tri[[0, 6, 11, 15, 18, 20]] = 1e-4
    jitter = np.random.default_rng(0).uniform(-30e-6, 30e-6, 20)
    cases = {"on the grid": lambda k: 0.01 * k, "jitter": lambda k: 0.01 * k + jitter[k],
             "no mission": lambda k: None}
    for name, mission_t in cases.items():
        cyc = _cycle(tmp_path / name.replace(" ", "_"))
        cyc._ground_z = 0.0
        cyc._start_mission(np.zeros(9))
        t0 = cyc.takeoff_s + 1.0
        c = np.linspace(0.01, 0.02, cyc.adapt.filter.y.shape[0])
        cyc.adapt.learner.predict = lambda zeta, c=c: c.copy()
        cyc.adapt.observe = lambda *a: None
        for k in range(20):
            mt = None if mission_t(k) is None else t0 + mission_t(k)
            cyc.sup.update = lambda now, inp, mt=mt: Decision(
                state=State.MISSION if mt is not None else State.HOLD,
                setpoint=Setpoint.CONTROLLER, command=None, events=(), mission_t_s=mt)
            cyc.sup._state = State.MISSION
            odom = codec.odometry_from_fields(
                int(1e6 * (5.0 + 0.01 * k)), 1, 1, (0.0, -1.8, -1.0), (1.0, 0.0, 0.0, 0.0),
                (0.0, 0.5, 0.0), (0.0, 0.0, 0.0), tuple(tri), tuple(tri), 0, 0, 100)
            cyc.run(5.0 + 0.01 * k, CycleInputs(odometry=odom, odometry_age_s=0.001))
            cyc.after_send()
        a = cyc.adapt.filter.a
        np.testing.assert_allclose(cyc.adapt.filter.y, c * (1 - (1 - a) ** 20), rtol=1e-12,
                                   err_msg=name)
