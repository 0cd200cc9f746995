"""Skid-steer model (paper eq. 22): analytic values, Jacobians vs finite differences, rows."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.vehicle import SKID_STEER_50KG, SkidSteer

P = SKID_STEER_50KG
MODEL = SkidSteer(P)


def _central_fd(fun, z, h=1e-6):
    cols = []
    for i in range(z.size):
        dz = np.zeros_like(z)
        dz[i] = h
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * h))
    return np.column_stack(cols)


def test_dimensions_and_flags():
    assert (MODEL.n, MODEL.m, MODEL.is_linear) == (5, 2, False)
    assert len(MODEL.state_names) == 5 and len(MODEL.input_names) == 2
    with pytest.raises(NotImplementedError):
        MODEL.affine_terms()


def test_wheel_speed_maps_are_inverse():
    w = MODEL.wheel_speeds(1.2, -0.4)
    x = np.array([0, 0, 0, *w])
    np.testing.assert_allclose(MODEL.body_velocity(x), [1.2, -0.4], atol=1e-14)
    # Straight driving: equal wheel speeds v / R.
    np.testing.assert_allclose(MODEL.wheel_speeds(0.33, 0.0), [2.0, 2.0])


def test_f_analytic_straight_and_turning():
    r, t = P.wheel_radius_m, P.track_m
    # Driving straight north-east at 1 m/s, commanded 1.5 m/s and 0.2 rad/s.
    theta = math.pi / 4
    w = 1.0 / r
    x = np.array([0.0, 0.0, theta, w, w])
    xd = MODEL.f(x, np.array([1.5, 0.2]))
    np.testing.assert_allclose(xd[:3], [math.cos(theta), math.sin(theta), 0.0], atol=1e-14)
    v_dot = P.k_f_n_s_m / P.mass_kg * 0.5  # F / m
    omega_dot = P.k_tau_n_m_s_rad / P.inertia_kg_m2 * 0.2  # tau / J
    np.testing.assert_allclose(
        xd[3:], [v_dot / r - t / (2 * r) * omega_dot, v_dot / r + t / (2 * r) * omega_dot]
    )
    # The wheel accelerations reproduce (v_dot, omega_dot) through v, omega definitions.
    np.testing.assert_allclose(
        MODEL.body_velocity(np.array([0, 0, 0, *xd[3:]])), [v_dot, omega_dot]
    )


def test_nominal_input_is_velocity_loop_rest_point():
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = np.array([*rng.normal(size=2), rng.uniform(-4, 4), *rng.normal(size=2) * 5])
        xd = MODEL.f(x, MODEL.nominal_input(x))
        np.testing.assert_allclose(xd[3:], [0.0, 0.0], atol=1e-12)


wheel = st.floats(-20.0, 20.0)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-10, 10), st.floats(-10, 10), st.floats(-7, 7), wheel, wheel,
    st.floats(-3, 3), st.floats(-3, 3),
)  # fmt: skip
def test_jacobians_match_central_differences(px, py, th, wl, wr, vd, wd):
    x = np.array([px, py, th, wl, wr])
    u = np.array([vd, wd])
    a, b = MODEL.jacobians(x, u)
    assert a.shape == (5, 5) and b.shape == (5, 2)
    a_fd = _central_fd(lambda z: MODEL.f(z, u), x)
    b_fd = _central_fd(lambda z: MODEL.f(x, z), u)
    np.testing.assert_allclose(a, a_fd, atol=1e-6 * (1 + np.max(np.abs(a))))
    np.testing.assert_allclose(b, b_fd, atol=1e-6 * (1 + np.max(np.abs(b))))


def test_velocity_loop_time_constant():
    # Linear velocity loop: v converges as exp(-t K_f / m); Euler-integrate and compare.
    x = np.zeros(5)
    u = np.array([1.0, 0.0])
    dt, steps = 1e-4, 2000  # 0.2 s = one time constant
    for _ in range(steps):
        x = x + dt * MODEL.f(x, u)
    v = MODEL.body_velocity(x)[0]
    assert P.v_time_constant_s == pytest.approx(0.2)
    assert v == pytest.approx(1.0 - math.exp(-1.0), abs=1e-3)


def test_velocity_rows():
    g_mat, g = MODEL.longitudinal_velocity_rows(-0.5, 1.0)
    assert g_mat.shape == (2, 5) and g.shape == (2,)
    rng = np.random.default_rng(4)
    for _ in range(200):
        x = np.array([0, 0, 0, *rng.uniform(-12, 12, size=2)])
        v = MODEL.body_velocity(x)[0]
        assert bool(np.all(g_mat @ x <= g)) == (-0.5 <= v <= 1.0)
    g_mat, g = MODEL.yaw_rate_rows(-1.0, 1.0)
    x = np.array([0, 0, 0, *MODEL.wheel_speeds(0.3, 0.9)])
    assert np.all(g_mat @ x <= g)
    x = np.array([0, 0, 0, *MODEL.wheel_speeds(0.3, 1.1)])
    assert not np.all(g_mat @ x <= g)


@pytest.mark.parametrize(("lo", "hi", "name"), [(1.0, 0.5, "v_min"), (0.0, math.inf, "v_max")])
def test_bad_rows_fail(lo, hi, name):
    with pytest.raises(ValueError, match=name):
        MODEL.longitudinal_velocity_rows(lo, hi)


@pytest.mark.parametrize(
    "field", ["wheel_radius_m", "track_m", "mass_kg", "inertia_kg_m2", "k_f_n_s_m"]
)
def test_bad_params_fail_at_construction(field):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(P, **{field: 0.0})
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(P, **{field: math.nan})
