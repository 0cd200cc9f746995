"""Quadrotor translational model and the vehicle parameter sets."""

import dataclasses
import math

import numpy as np
import pytest

from repc_companion.vehicle import (
    GRAVITY_M_S2,
    HEXAROTOR_3_46KG,
    QUADROTOR_0_79KG,
    QuadrotorTranslational,
    ThrustCurve,
    VehicleParams,
)
from repc_companion.vehicle.attitude import thrust_vector_to_setpoint

PARAM_SETS = [QUADROTOR_0_79KG, HEXAROTOR_3_46KG]


@pytest.mark.parametrize("drag", [0.0, 0.35])
def test_hover_is_an_equilibrium_at_rest(drag):
    model = QuadrotorTranslational(QUADROTOR_0_79KG, drag_per_s=drag)
    x = np.array([1.0, -2.0, -3.0, 0.0, 0.0, 0.0])
    u_star = model.nominal_input(x)
    np.testing.assert_array_equal(u_star, [0.0, 0.0, -GRAVITY_M_S2])
    np.testing.assert_array_equal(model.f(x, u_star), np.zeros(6))


def test_f_analytic_values():
    model = QuadrotorTranslational(HEXAROTOR_3_46KG, drag_per_s=0.5)
    x = np.array([0, 0, 0, 1.0, -2.0, 0.5])
    u = np.array([0.3, 0.0, -9.0])
    expected_acc = u + np.array([0, 0, GRAVITY_M_S2]) - 0.5 * x[3:]
    np.testing.assert_allclose(model.f(x, u), np.concatenate([x[3:], expected_acc]), atol=1e-15)


@pytest.mark.parametrize("drag", [0.0, 0.2])
def test_affine_terms_reproduce_f(drag):
    model = QuadrotorTranslational(QUADROTOR_0_79KG, drag_per_s=drag)
    assert model.is_linear
    a_c, b_c, e_c = model.affine_terms()
    assert a_c.shape == (6, 6) and b_c.shape == (6, 3) and e_c.shape == (6,)
    rng = np.random.default_rng(0)
    for _ in range(100):
        x, u = rng.normal(size=6) * 5, rng.normal(size=3) * 10
        np.testing.assert_allclose(a_c @ x + b_c @ u + e_c, model.f(x, u), atol=1e-12)
        a, b = model.jacobians(x, u)
        np.testing.assert_array_equal(a, a_c)
        np.testing.assert_array_equal(b, b_c)
    # Returned arrays are copies: mutating them does not change the model.
    a_c[0, 0] = 99.0
    assert model.affine_terms()[0][0, 0] == 0.0


def test_names_match_dimensions():
    model = QuadrotorTranslational(QUADROTOR_0_79KG)
    assert len(model.state_names) == model.n == 6
    assert len(model.input_names) == model.m == 3


@pytest.mark.parametrize("params", PARAM_SETS, ids=lambda p: p.name)
def test_parameter_sets_are_plausible(params):
    weight = params.mass_kg * GRAVITY_M_S2
    assert 1.8 <= params.t_max_n / weight <= 3.0
    assert 0.0 < params.t_min_n < 0.3 * weight
    assert math.radians(20) <= params.tilt_max_rad <= math.radians(45)
    assert params.thrust_curve.thrust_n(params.hover_throttle) == pytest.approx(weight, rel=1e-12)
    # Hover input is strictly inside the box.
    lo, hi = params.input_bounds_ned_m_s2()
    u_star = np.array([0.0, 0.0, -GRAVITY_M_S2])
    assert np.all(lo < u_star) and np.all(u_star < hi)


def test_paper_masses():
    assert QUADROTOR_0_79KG.mass_kg == 0.79
    assert HEXAROTOR_3_46KG.mass_kg == 3.46


def test_input_box_values_and_rows():
    p = QUADROTOR_0_79KG
    lo, hi = p.input_bounds_ned_m_s2()
    h = GRAVITY_M_S2 * math.tan(math.radians(35.0))
    np.testing.assert_allclose(lo, [-h, -h, -p.t_max_n / 0.79])
    np.testing.assert_allclose(hi, [h, h, -p.t_min_n / 0.79])
    g_mat, g = p.input_constraint_rows()
    rng = np.random.default_rng(1)
    for _ in range(200):
        u = rng.uniform(lo - 1.0, hi + 1.0)
        inside_box = bool(np.all(lo <= u) and np.all(u <= hi))
        assert bool(np.all(g_mat @ u <= g)) == inside_box


def test_tilt_cone_rows_keep_tilt_within_limit():
    p = QUADROTOR_0_79KG
    g_mat, g = p.tilt_cone_rows(8)
    assert g_mat.shape == (8, 3) and np.all(g == 0)
    rng = np.random.default_rng(2)
    n_inside = 0
    for _ in range(2000):
        u = np.array([*rng.uniform(-15, 15, size=2), rng.uniform(-20, 0.5)])
        if np.all(g_mat @ u <= 0.0) and u[2] < 0:
            n_inside += 1
            tilt = math.atan2(math.hypot(u[0], u[1]), -u[2])
            assert tilt <= p.tilt_max_rad + 1e-12
    assert n_inside > 100
    # The inscribed polygon touches the cone at its vertices: tilt_max is reached there.
    corner = np.array([math.tan(p.tilt_max_rad) * 9.8, 0.0, -9.8])
    corner[:2] = np.array([math.cos(math.pi / 8), math.sin(math.pi / 8)]) * corner[0]
    assert np.max(g_mat @ corner) == pytest.approx(0.0, abs=1e-9)


def test_box_corner_exceeds_tilt_and_attitude_clamps_it():
    # Documented limitation of the DESIGN.md box: its corner is beyond the tilt limit.
    p = QUADROTOR_0_79KG
    _lo, hi = p.input_bounds_ned_m_s2()
    u = np.array([hi[0], hi[1], -GRAVITY_M_S2])
    tilt = math.atan2(math.hypot(u[0], u[1]), -u[2])
    assert math.degrees(tilt) == pytest.approx(44.7, abs=0.1)
    sp = thrust_vector_to_setpoint(u, 0.0, p)
    assert sp.tilt_clamped and sp.tilt_rad == pytest.approx(p.tilt_max_rad, abs=1e-12)


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"mass_kg": -1.0}, "mass_kg"),
        ({"mass_kg": 0.8}, "mass_kg"),
        ({"t_min_n": -0.1}, "t_min_n"),
        ({"t_min_n": 8.0}, "t_min_n"),
        ({"tilt_max_rad": 0.0}, "tilt_max_rad"),
        ({"tilt_max_rad": math.pi / 2}, "tilt_max_rad"),
        ({"tilt_max_rad": float("nan")}, "tilt_max_rad"),
        ({"thrust_curve": None}, "thrust_curve"),
    ],
)
def test_bad_vehicle_params_fail_at_construction(change, name):
    with pytest.raises(ValueError, match=name):
        dataclasses.replace(QUADROTOR_0_79KG, **change)


@pytest.mark.parametrize("drag", [-0.1, float("inf"), "0.1"])
def test_bad_drag_fails_at_construction(drag):
    with pytest.raises(ValueError, match="drag_per_s"):
        QuadrotorTranslational(QUADROTOR_0_79KG, drag_per_s=drag)


def test_custom_params_construct():
    p = VehicleParams(
        name="x",
        mass_kg=1.5,
        t_min_n=1.0,
        tilt_max_rad=0.5,
        thrust_curve=ThrustCurve(hover_throttle=0.45, mass_kg=1.5, thr_mdl_fac=1.0),
    )
    assert p.t_max_n == pytest.approx(1.5 * GRAVITY_M_S2 / 0.45**2)


def test_lag_model_hover_equilibrium_and_step_response():
    """The attitude-lag model: hover (a = u* = -g e_z) is an equilibrium, and a commanded
    thrust-acceleration step reaches 1 - 1/e of its value after one lag time."""
    from repc_companion.control.discretize import Discretizer
    from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslationalLag

    model = QuadrotorTranslationalLag(QUADROTOR_0_79KG, lag_s=0.15)
    g = QUADROTOR_0_79KG.gravity_m_s2
    x_hover = np.zeros(9)
    x_hover[8] = -g
    u_star = model.nominal_input(x_hover)
    np.testing.assert_allclose(model.f(x_hover, u_star), np.zeros(9), atol=1e-12)
    disc = Discretizer(model, 0.01)
    x = x_hover.copy()
    u = u_star + np.array([1.0, 0.0, 0.0])
    for _ in range(15):
        x = disc.predict(x, u)
    assert abs(x[6] - (1.0 - np.exp(-1.0))) < 1e-9
    with pytest.raises(ValueError, match="lag_s"):
        QuadrotorTranslationalLag(QUADROTOR_0_79KG, lag_s=0.0)


@pytest.mark.parametrize("drag", [0.0, 0.35])
def test_reference_thrust_is_the_exact_zoh_input_of_the_velocity_steps(drag):
    """reference_thrust(v, dt) gives a_k such that one exact ZOH step of
    v_dot = a + g e_z - c v from v_k under a_k lands on v_{k+1}: the model flies the reference
    velocity (here a seeded random one) with these inputs."""
    from repc_companion.control.discretize import Discretizer

    model = QuadrotorTranslational(QUADROTOR_0_79KG, drag_per_s=drag)
    dt = 0.01
    rng = np.random.default_rng(3)
    v = np.cumsum(rng.normal(0.0, 0.05, (26, 3)), axis=0)
    a = model.reference_thrust(v, dt)
    assert a.shape == (25, 3)
    disc = Discretizer(model, dt)
    for k in range(25):
        x = np.r_[np.zeros(3), v[k]]
        np.testing.assert_allclose(disc.predict(x, a[k])[3:], v[k + 1], atol=1e-12)


def test_reference_thrust_of_hover_and_of_cruise():
    model = QuadrotorTranslational(QUADROTOR_0_79KG, drag_per_s=0.2)
    g = QUADROTOR_0_79KG.gravity_m_s2
    np.testing.assert_allclose(model.reference_thrust(np.zeros((4, 3)), 0.01),
                               np.tile([0.0, 0.0, -g], (3, 1)), atol=1e-12)
    cruise = np.tile([1.5, -0.5, 0.0], (4, 1))       # constant velocity: only drag to hold
    np.testing.assert_allclose(model.reference_thrust(cruise, 0.01),
                               np.tile([0.3, -0.1, -g], (3, 1)), atol=1e-9)
