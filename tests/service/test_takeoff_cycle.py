"""The takeoff in the control cycle (pure): built once a flight, from where the vehicle is;
refused before it is flown when the estimate makes it impossible.

A stale state during the climb (HOLD) resumes the same takeoff: before, the takeoff was
rebuilt from the vehicle's height in the air, so the reference jumped, the ground level moved
up with it (``landed`` read True 0.5 m up) and, in the hover at the mission's start, the
rebuild raised in the loop (the start no longer above the vehicle).
"""

from __future__ import annotations

import numpy as np

from repc_companion.config import build_settings
from repc_companion.demo.run import demo_config
from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.service.cycle import ControlCycle, CycleInputs
from repc_companion.service.supervisor import State

from .test_cycle_noise_source import _tri

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
OFFBOARD = 6 << 16
POSCTL = 3 << 16
DT = 0.01
START_Z = -1.0          # the hover scenario's mission start (NED)


def _heartbeat(armed: bool, offboard: bool) -> codec.Heartbeat:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ARMED if armed else 0)
    return codec.heartbeat_from_fields(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                       base, OFFBOARD if offboard else POSCTL,
                                       mavlink.MAV_STATE_ACTIVE, 3, 1, 1)


def _odometry(k: int, pos, vel=(0.0, 0.0, 0.0), reset_counter: int = 0) -> codec.Odometry:
    return codec.odometry_from_fields(
        10_000 * k, 1, 1, tuple(pos), (1.0, 0.0, 0.0, 0.0), tuple(vel), (0.0, 0.0, 0.0),
        _tri([0.004 ** 2] * 3 + [1e-4] * 3), _tri([0.006 ** 2] * 3 + [1e-4] * 3),
        reset_counter, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0, src_system=1, src_component=1)


class _Flight:
    """A ControlCycle (the demo's hover settings, loop.start auto) driven one cycle a call;
    the supervisor's inputs are kept (``inputs``)."""

    def __init__(self, tmp_path):
        cfg = demo_config("hover", "robust-epc", 14550, 17447, tmp_path, False, "px4",
                          {"loop": {"start": "auto"}, "supervisor": {"param_check": "off"}})
        self.cyc = ControlCycle(build_settings(cfg))
        assert float(self.cyc.base_mission.start_ned_m[2]) == START_Z
        self.k = 0
        self.inputs = []
        self.outputs = []
        self.states = []
        update = self.cyc.sup.update

        def spy(now_s, inp):
            self.inputs.append(inp)
            return update(now_s, inp)

        self.cyc.sup.update = spy

    def step(self, pos, armed, offboard, age_s=0.001, vel=(0.0, 0.0, 0.0), reset_counter=0):
        out = self.cyc.run(DT * self.k, CycleInputs(
            odometry=_odometry(self.k, pos, vel, reset_counter), odometry_age_s=age_s,
            heartbeat=_heartbeat(armed, offboard), heartbeat_age_s=0.0))
        self.cyc.after_send()
        self.k += 1
        self.outputs.append(out)
        self.states.append(self.cyc.state)
        return out

    def kinds(self) -> list[str]:
        return [e.kind for out in self.outputs for e in out.events if e.to_state]

    def to_takeoff(self, ground=(0.0, 0.0, 0.0)):
        """IDLE -> PREFLIGHT -> ARMING -> TAKEOFF on the ground at ``ground``."""
        for _ in range(50):
            self.step(ground, False, False)
        for _ in range(100):
            self.step(ground, False, True)
        for _ in range(5):
            self.step(ground, True, True)
        assert self.cyc.state is State.TAKEOFF, self.kinds()

    def climb_until(self, done):
        """Follow the takeoff's reference exactly until ``done(mission time, reference)``."""
        while True:
            t = self.cyc._mission_t_hint
            r = self.cyc.mission.horizon(t, DT, 1)[0]
            if done(t, r):
                return r
            self.step(r[:3], True, True, vel=r[3:6])

    def reference_z(self) -> float:
        return float(self.cyc.mission.horizon(self.cyc._mission_t_hint, DT, 1)[0][2])


def test_a_hold_in_the_climb_resumes_the_same_takeoff(tmp_path):
    f = _Flight(tmp_path)
    f.to_takeoff()
    f.climb_until(lambda t, r: r[2] < -0.5)
    mission, takeoff_s, ref_z = f.cyc.mission, f.cyc.takeoff_s, f.reference_z()
    up = (0.0, 0.0, -0.5)
    for _ in range(30):
        f.step(up, True, True, age_s=0.8)             # the state goes stale: HOLD
    for _ in range(25):
        f.step(up, True, True)                        # fresh again: TAKEOFF resumed
    assert f.kinds()[-2:] == ["state_stale", "state_recovered"]
    assert f.cyc.state is State.TAKEOFF
    assert f.cyc.mission is mission and f.cyc.takeoff_s == takeoff_s
    # the reference goes on from where the clock paused (was rebuilt: -0.93 m, a 0.4 m jump)
    assert abs(f.reference_z() - ref_z) < 0.05, (f.reference_z(), ref_z)
    assert not f.inputs[-1].landed                     # 0.5 m up, armed: not landed


def test_a_hold_at_the_mission_start_does_not_end_the_loop(tmp_path):
    """Stale in the takeoff's hover at the start, fresh again 2 cm above it: the rebuilt
    takeoff raised (the start not above the vehicle); the same one goes on."""
    f = _Flight(tmp_path)
    f.to_takeoff()
    f.climb_until(lambda t, r: t > f.cyc.takeoff_s - 0.8)
    above = (0.0, 0.0, START_Z - 0.02)
    for _ in range(30):
        f.step(above, True, True, age_s=0.8)
    for _ in range(120):
        f.step(above, True, True)
    assert f.kinds()[-3:] == ["state_stale", "state_recovered", "takeoff_complete"]
    assert f.cyc.state is State.MISSION


def test_a_mission_start_not_above_the_vehicle_is_refused_before_anything_is_sent(tmp_path):
    """The estimator's origin below the vehicle: the ground reads 5 cm above the mission's
    start. Nothing is requested; one error names both heights."""
    f = _Flight(tmp_path)
    ground = (0.0, 0.0, START_Z - 0.05)
    for _ in range(200):
        f.step(ground, False, False)
    assert f.cyc.state is State.STOPPED and f.kinds() == ["takeoff_refused"]
    event = next(e for out in f.outputs for e in out.events if e.kind == "takeoff_refused")
    assert "z = -1.00 m" in event.message and "z = -1.05 m" in event.message
    assert {out.setpoint for out in f.outputs} == {None}
    assert {out.command for out in f.outputs} == {None}


def test_a_refusal_while_arming_hands_back_instead_of_taking_off(tmp_path):
    """The estimate jumps above the mission's start between the mode switch and the arming:
    no TAKEOFF (its climb cannot be built), a hand-back."""
    f = _Flight(tmp_path)
    ground = (0.0, 0.0, 0.0)
    for _ in range(50):
        f.step(ground, False, False)
    for _ in range(100):
        f.step(ground, False, True)
    assert f.cyc.state is State.ARMING
    for _ in range(5):
        f.step((0.0, 0.0, START_Z - 0.2), True, True)
    assert f.kinds()[-1] == "takeoff_refused" and f.cyc.state is State.HANDBACK
    assert State.TAKEOFF not in f.states
    assert f.cyc.mission is None


def test_an_estimator_reset_moves_the_ground_with_the_frame(tmp_path):
    """A reset that moves the estimate 0.4 m down (reset_counter changes) in the climb: the
    ground level moves with the reference, so 0.5 m up does not read as landed."""
    f = _Flight(tmp_path)
    f.to_takeoff()
    r = f.climb_until(lambda t, r: r[2] < -0.5)
    f.step(r[:3], True, True, vel=r[3:6])
    jumped = np.asarray(r[:3]) + np.array([0.0, 0.0, 0.4])   # 0.4 m lower in the new frame
    for _ in range(3):
        f.step(jumped, True, True, vel=r[3:6], reset_counter=1)
    assert "estimator_reset" in [e.kind for out in f.outputs for e in out.events]
    assert f.cyc._ground_z == 0.4
    hover = jumped.copy()
    for _ in range(5):
        f.step(hover, True, True, reset_counter=1)
    assert not f.inputs[-1].landed
