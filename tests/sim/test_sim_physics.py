"""Physics of the plant: hover, free fall, attitude step response, ground contact, motor lag."""

import math

import numpy as np
import pytest
from repc_sim.attitude_control import AttitudeCommand, AttitudeController
from repc_sim.frames import quat_from_euler, quat_to_euler
from repc_sim.rigid_body import GRAVITY_M_S2, MultirotorBody
from repc_sim.vehicle import PRESETS, VehicleParams

DT_S = 0.01


def _vehicle(name: str) -> VehicleParams:
    return VehicleParams.model_validate(PRESETS[name])


def _fly(vehicle, cmd, seconds, pos=(0.0, 0.0, -10.0), q=None, wind=(0.0, 0.0, 0.0), rotor=0.0):
    body = MultirotorBody(vehicle, np.array(pos), quat_from_euler(0, 0, 0) if q is None else q)
    body.rotor_throttle[:] = rotor
    ctl = AttitudeController(vehicle)
    hist = []
    for _ in range(round(seconds / DT_S)):
        body.advance(ctl, cmd, np.array(wind), DT_S, 5)
        hist.append((body.pos_ned_m.copy(), body.vel_ned_m_s.copy(), body.q_wxyz.copy()))
    return body, hist


@pytest.mark.parametrize("preset", ["quadrotor_0p79kg", "hexarotor_3p46kg"])
def test_hover_throttle_holds_altitude(preset):
    v = _vehicle(preset)
    level = AttitudeCommand(quat_from_euler(0, 0, 0), np.zeros(3), v.hover_throttle())
    body, _ = _fly(v, level, 3.0, rotor=v.hover_throttle())
    assert abs(body.pos_ned_m[2] + 10.0) < 1e-3
    assert abs(body.vel_ned_m_s[2]) < 0.01


def test_thrust_curve_is_not_linear_in_throttle():
    v = _vehicle("quadrotor_0p79kg")
    linear_guess = v.mass_kg * GRAVITY_M_S2 / (v.rotor_count * v.rotor_max_thrust_n)
    assert v.hover_throttle() - linear_guess > 0.05
    cmd = AttitudeCommand(quat_from_euler(0, 0, 0), np.zeros(3), linear_guess)
    body, _ = _fly(v, cmd, 2.0, rotor=linear_guess)
    assert body.vel_ned_m_s[2] > 0.5  # the linear guess sinks: normalization matters


def test_free_fall_matches_linear_drag_solution():
    v = _vehicle("quadrotor_0p79kg")
    off = AttitudeCommand(None, np.zeros(3), 0.0, motors_off=True)
    body, _ = _fly(v, off, 1.0, pos=(0.0, 0.0, -50.0))
    c, m, t = v.drag_coeff_n_s_m[2], v.mass_kg, 1.0
    vt = m * GRAVITY_M_S2 / c
    v_expect = vt * (1 - math.exp(-c * t / m))
    z_expect = -50.0 + vt * (t - m / c * (1 - math.exp(-c * t / m)))
    assert body.vel_ned_m_s[2] == pytest.approx(v_expect, rel=2e-3)
    assert body.pos_ned_m[2] == pytest.approx(z_expect, abs=5e-3)
    assert np.allclose(body.vel_ned_m_s[:2], 0.0)


@pytest.mark.parametrize("preset", ["quadrotor_0p79kg", "hexarotor_3p46kg"])
def test_attitude_step_response_settles(preset):
    v = _vehicle(preset)
    target = math.radians(20.0)
    cmd = AttitudeCommand(quat_from_euler(target, 0, 0), np.zeros(3), v.hover_throttle())
    _, hist = _fly(v, cmd, 1.5, rotor=v.hover_throttle())
    roll = np.array([quat_to_euler(q)[0] for _, _, q in hist])
    t_settle = 0.6
    assert roll.max() < target * 1.25  # bounded overshoot
    late = roll[round(t_settle / DT_S) :]
    assert np.all(np.abs(late - target) < math.radians(1.5))
    rise = np.argmax(roll > 0.9 * target) * DT_S
    assert 0.03 < rise < 0.4


def test_ground_contact_disarmed_and_idle_and_liftoff():
    v = _vehicle("quadrotor_0p79kg")
    off = AttitudeCommand(None, np.zeros(3), 0.0, motors_off=True)
    body, _ = _fly(v, off, 1.0, pos=(1.0, 2.0, 0.0))
    assert body.landed and body.pos_ned_m.tolist() == [1.0, 2.0, 0.0]
    assert np.all(body.vel_ned_m_s == 0.0)
    idle = AttitudeCommand(quat_from_euler(0, 0, 0), np.zeros(3), 0.0)
    body, _ = _fly(v, idle, 1.0, pos=(0.0, 0.0, 0.0))
    assert body.landed and body.pos_ned_m[2] == 0.0
    climb = AttitudeCommand(quat_from_euler(0, 0, 0), np.zeros(3), v.hover_throttle() + 0.1)
    body, _ = _fly(v, climb, 1.0, pos=(0.0, 0.0, 0.0))
    assert not body.landed and body.pos_ned_m[2] < -0.3


def test_touchdown_stops_on_the_ground():
    v = _vehicle("quadrotor_0p79kg")
    off = AttitudeCommand(None, np.zeros(3), 0.0, motors_off=True)
    body, hist = _fly(v, off, 1.5, pos=(0.0, 0.0, -2.0))
    assert body.landed and body.pos_ned_m[2] == 0.0
    assert max(p[2] for p, _, _ in hist) <= 0.0


def test_motor_lag_is_first_order():
    v = _vehicle("quadrotor_0p79kg")
    ctl = AttitudeController(v)
    body = MultirotorBody(v, np.array([0.0, 0.0, -10.0]), quat_from_euler(0, 0, 0))
    cmd = AttitudeCommand(quat_from_euler(0, 0, 0), np.zeros(3), 0.8)
    n = round(v.motor_time_constant_s / 0.002)  # one time constant in 2 ms substeps
    body.advance(ctl, cmd, np.zeros(3), 0.002 * n, n)
    assert np.allclose(body.rotor_throttle, 0.8 * (1 - math.exp(-1)), rtol=0.02)
