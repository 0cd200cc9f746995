"""Thrust vector <-> attitude quaternion + normalized thrust (DESIGN.md section 3)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.vehicle import (
    GRAVITY_M_S2,
    HEXAROTOR_3_46KG,
    QUADROTOR_0_79KG,
    ThrustCurve,
    euler_zyx_to_quat,
    quat_to_euler_zyx,
    quat_to_rotation_matrix,
    setpoint_to_thrust_vector,
    thrust_vector_to_setpoint,
)

P = QUADROTOR_0_79KG
HOVER = np.array([0.0, 0.0, -GRAVITY_M_S2])
yaws = st.floats(-math.pi, math.pi)
fractions = st.floats(0.0, 1.0)


def _thrust_vector(params, tilt_frac, azimuth, thrust_frac):
    """A thrust acceleration strictly inside the tilt and thrust limits."""
    tilt = 0.999 * tilt_frac * params.tilt_max_rad
    t_n = params.t_min_n + (0.001 + 0.998 * thrust_frac) * (params.t_max_n - params.t_min_n)
    z_b = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth),
                    math.cos(tilt)])  # fmt: skip
    return -z_b * t_n / params.mass_kg


def _assert_unflagged(sp):
    assert not (sp.tilt_clamped or sp.thrust_saturated or sp.inverted_request)
    assert not (sp.invalid_input or sp.saturated)


@pytest.mark.parametrize("params", [QUADROTOR_0_79KG, HEXAROTOR_3_46KG], ids=lambda p: p.name)
@pytest.mark.parametrize("zyx", [False, True])
@settings(max_examples=150, deadline=None)
@given(fractions, st.floats(-math.pi, math.pi), fractions, yaws)
def test_round_trip_inside_limits(params, zyx, tilt_frac, azimuth, thrust_frac, yaw):
    u = _thrust_vector(params, tilt_frac, azimuth, thrust_frac)
    sp = thrust_vector_to_setpoint(u, yaw, params, zyx_yaw_exact=zyx)
    _assert_unflagged(sp)
    assert 0.0 <= sp.thrust_norm <= 1.0
    assert np.linalg.norm(sp.q_wxyz) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(sp.u_applied_ned_m_s2, u, atol=1e-12)
    u_back = setpoint_to_thrust_vector(sp.q_wxyz, sp.thrust_norm, params)
    np.testing.assert_allclose(u_back, u, atol=1e-9)
    # Body z axis is -u / |u|; collective thrust is mass |u|.
    rot = quat_to_rotation_matrix(sp.q_wxyz)
    np.testing.assert_allclose(rot[:, 2], -u / np.linalg.norm(u), atol=1e-12)
    assert sp.thrust_n == pytest.approx(params.mass_kg * np.linalg.norm(u), rel=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.0, math.pi])
def test_hover_is_yaw_only_and_hover_throttle(yaw):
    sp = thrust_vector_to_setpoint(HOVER, yaw, P)
    _assert_unflagged(sp)
    q_yaw = euler_zyx_to_quat(yaw, 0.0, 0.0)
    assert min(np.max(np.abs(sp.q_wxyz - q_yaw)), np.max(np.abs(sp.q_wxyz + q_yaw))) < 1e-12
    assert sp.thrust_norm == pytest.approx(P.hover_throttle, abs=1e-12)
    assert sp.tilt_rad == 0.0


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(-math.pi, math.pi), fractions, yaws)
def test_yaw_matches_setpoint_at_moderate_tilt(tilt_frac, azimuth, thrust_frac, yaw):
    params = QUADROTOR_0_79KG
    # Moderate tilt: up to 10 deg.
    tilt_frac *= math.radians(10.0) / params.tilt_max_rad
    u = _thrust_vector(params, tilt_frac, azimuth, thrust_frac)
    sp = thrust_vector_to_setpoint(u, yaw, params)
    yaw_q = quat_to_euler_zyx(sp.q_wxyz)[0]
    # DESIGN.md construction: ZYX yaw within 0.9 deg at <= 10 deg tilt (second order) ...
    assert abs(math.remainder(yaw_q - yaw, 2 * math.pi)) < math.radians(0.9)
    # ... and exact in the sense it is built: body y axis perpendicular to x_c.
    y_b = quat_to_rotation_matrix(sp.q_wxyz)[:, 1]
    assert abs(y_b @ [math.cos(yaw), math.sin(yaw), 0.0]) < 1e-12
    # PX4 construction: ZYX yaw exact.
    sp_px4 = thrust_vector_to_setpoint(u, yaw, params, zyx_yaw_exact=True)
    yaw_px4 = quat_to_euler_zyx(sp_px4.q_wxyz)[0]
    assert abs(math.remainder(yaw_px4 - yaw, 2 * math.pi)) < 1e-9


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_yaw_exact_for_pure_pitch(yaw):
    # Accelerate along the heading: pure pitch, ZYX yaw exact with either construction.
    h = 3.0 * np.array([math.cos(yaw), math.sin(yaw)])
    u = np.array([*h, -GRAVITY_M_S2])
    sp = thrust_vector_to_setpoint(u, yaw, P)
    yaw_q, pitch_q, roll_q = quat_to_euler_zyx(sp.q_wxyz)
    assert abs(math.remainder(yaw_q - yaw, 2 * math.pi)) < 1e-12
    assert pitch_q == pytest.approx(-math.atan2(3.0, GRAVITY_M_S2), abs=1e-12)  # nose down
    assert roll_q == pytest.approx(0.0, abs=1e-12)


def test_tilt_clamp_keeps_vertical_component():
    u = np.array([20.0, -5.0, -GRAVITY_M_S2])
    sp = thrust_vector_to_setpoint(u, 0.0, P)
    assert sp.tilt_clamped and not sp.thrust_saturated
    ua = sp.u_applied_ned_m_s2
    assert ua[2] == pytest.approx(-GRAVITY_M_S2, abs=1e-12)
    assert sp.tilt_rad == pytest.approx(P.tilt_max_rad, abs=1e-12)
    # Horizontal direction preserved.
    assert math.atan2(ua[1], ua[0]) == pytest.approx(math.atan2(-5.0, 20.0), abs=1e-12)


def test_over_max_thrust_reduces_horizontal_first():
    a_max = P.t_max_n / P.mass_kg
    u = np.array([8.0, 0.0, -0.95 * a_max])  # tilt ok, magnitude too big
    sp = thrust_vector_to_setpoint(u, 0.0, P)
    assert sp.thrust_saturated and not sp.tilt_clamped
    assert sp.thrust_norm == pytest.approx(1.0, abs=1e-12)
    assert sp.u_applied_ned_m_s2[2] == pytest.approx(-0.95 * a_max, abs=1e-12)
    assert np.linalg.norm(sp.u_applied_ned_m_s2) == pytest.approx(a_max, rel=1e-12)
    # Vertical alone beyond the limit: vertical at full thrust.
    sp = thrust_vector_to_setpoint(np.array([2.0, 1.0, -3 * a_max]), 0.0, P)
    np.testing.assert_allclose(sp.u_applied_ned_m_s2, [0, 0, -a_max], atol=1e-12)
    assert sp.thrust_norm == 1.0 and sp.tilt_rad == 0.0


def test_below_min_thrust_raised_to_t_min():
    u = np.array([0.1, 0.0, -0.5])  # 0.5 m/s^2 up, below T_min / mass
    sp = thrust_vector_to_setpoint(u, 0.0, P)
    assert sp.thrust_saturated
    assert sp.thrust_n == pytest.approx(P.t_min_n, rel=1e-12)
    np.testing.assert_allclose(
        sp.u_applied_ned_m_s2 / np.linalg.norm(sp.u_applied_ned_m_s2), u / np.linalg.norm(u)
    )


@pytest.mark.parametrize("u", [[0.0, 0.0, 0.0], [0.0, 0.0, 5.0], [5e-324, 5e-324, 0.0]])
def test_zero_or_straight_down_request_gives_level_minimum_thrust(u):
    sp = thrust_vector_to_setpoint(np.array(u), 0.3, P)
    assert sp.inverted_request and sp.thrust_saturated
    assert sp.thrust_n == pytest.approx(P.t_min_n, rel=1e-9)
    assert sp.tilt_rad < 1e-9  # level: never inverted, never NaN
    assert quat_to_euler_zyx(sp.q_wxyz)[0] == pytest.approx(0.3, abs=1e-9)


@pytest.mark.parametrize("u", [[3.0, -4.0, 2.0], [5.0, 0.0, 0.0], [1e-3, 1e-3, 0.0]])
def test_inverted_request_with_horizontal_part_tilts_to_limit(u):
    sp = thrust_vector_to_setpoint(np.array(u), 0.3, P)
    assert sp.inverted_request and sp.thrust_saturated and sp.tilt_clamped
    assert sp.thrust_n == pytest.approx(P.t_min_n, rel=1e-9)
    assert sp.tilt_rad == pytest.approx(P.tilt_max_rad, abs=1e-9)
    ua = sp.u_applied_ned_m_s2
    assert ua[2] < 0.0  # still thrusting up: upright
    assert math.atan2(ua[1], ua[0]) == pytest.approx(math.atan2(u[1], u[0]), abs=1e-12)


def test_non_finite_input_gives_level_hover_and_flag():
    sp = thrust_vector_to_setpoint(np.array([np.nan, 0.0, -9.0]), 0.5, P)
    assert sp.invalid_input and sp.saturated
    assert sp.thrust_norm == pytest.approx(P.hover_throttle)
    assert quat_to_euler_zyx(sp.q_wxyz)[0] == pytest.approx(0.5)
    sp = thrust_vector_to_setpoint(HOVER, math.inf, P)
    assert sp.invalid_input and np.all(np.isfinite(sp.q_wxyz))


def test_curve_weaker_than_params_reports_saturation():
    weak = ThrustCurve(hover_throttle=0.9, mass_kg=P.mass_kg, thr_mdl_fac=0.5)
    assert weak.t_max_n < P.t_max_n
    u = np.array([0.0, 0.0, -0.99 * P.t_max_n / P.mass_kg])
    sp = thrust_vector_to_setpoint(u, 0.0, P, curve=weak)
    assert sp.thrust_saturated and sp.thrust_norm == 1.0
    assert sp.thrust_n == pytest.approx(weak.t_max_n)
    np.testing.assert_allclose(
        setpoint_to_thrust_vector(sp.q_wxyz, sp.thrust_norm, P, weak), sp.u_applied_ned_m_s2
    )


anything = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=400, deadline=None)
@given(anything, anything, anything, anything)
def test_never_nan_and_always_within_limits(ux, uy, uz, yaw):
    sp = thrust_vector_to_setpoint(np.array([ux, uy, uz]), yaw, P)
    assert np.all(np.isfinite(sp.q_wxyz)) and np.all(np.isfinite(sp.u_applied_ned_m_s2))
    assert np.linalg.norm(sp.q_wxyz) == pytest.approx(1.0, abs=1e-12)
    assert 0.0 <= sp.thrust_norm <= 1.0
    assert sp.tilt_rad <= P.tilt_max_rad + 1e-9
    assert P.t_min_n * (1 - 1e-9) <= sp.thrust_n <= P.t_max_n * (1 + 1e-9)
    # The reported applied vector is what the setpoint realizes.
    np.testing.assert_allclose(
        setpoint_to_thrust_vector(sp.q_wxyz, sp.thrust_norm, P),
        sp.u_applied_ned_m_s2,
        atol=1e-9 * (1 + np.linalg.norm(sp.u_applied_ned_m_s2)),
    )


def test_inverse_clips_throttle():
    q = np.array([1.0, 0, 0, 0])
    np.testing.assert_allclose(
        setpoint_to_thrust_vector(q, 2.0, P), [0, 0, -P.t_max_n / P.mass_kg], atol=1e-12
    )
    np.testing.assert_allclose(setpoint_to_thrust_vector(q, -1.0, P), [0, 0, 0], atol=1e-15)
