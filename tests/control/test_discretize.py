"""Acceptance point 8: exact ZOH, RK4 Jacobians, Discretizer.version."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.control.discretize import (
    Discretizer,
    discretize,
    predict,
    rk4_with_jacobians,
    zoh,
)
from repc_companion.vehicle import (
    QUADROTOR_0_79KG,
    SKID_STEER_50KG,
    QuadrotorTranslational,
    SkidSteer,
)

from ._ctl import G_M_S2, double_integrator_ab

HYP = dict(derandomize=True, deadline=None)


@pytest.mark.parametrize("dt", [0.01, 0.005, 0.1])
def test_quadrotor_zoh_is_the_analytic_double_integrator(dt):
    model = QuadrotorTranslational(QUADROTOR_0_79KG)
    rng = np.random.default_rng(0)
    x = rng.normal(size=6)
    u = rng.normal(size=3) + np.array([0, 0, -G_M_S2])
    dm = discretize(model, x, u, dt)
    a, b = double_integrator_ab(dt, 3)
    np.testing.assert_allclose(dm.A, a, rtol=0, atol=1e-14)
    np.testing.assert_allclose(dm.B, b, rtol=0, atol=1e-15)
    acc = u + np.array([0, 0, G_M_S2])
    exp_next = np.concatenate([x[:3] + dt * x[3:] + 0.5 * dt * dt * acc, x[3:] + dt * acc])
    np.testing.assert_allclose(predict(model, x, u, dt), exp_next, atol=1e-13)
    np.testing.assert_allclose(dm.c0, exp_next - x, atol=1e-13)
    # Hover at rest is an equilibrium: c0 = 0.
    hover = discretize(model, x * [1, 1, 1, 0, 0, 0], model.nominal_input(x), dt)
    np.testing.assert_allclose(hover.c0, 0.0, atol=1e-15)


def test_quadrotor_zoh_with_drag_is_exact():
    k, dt = 0.4, 0.05
    model = QuadrotorTranslational(QUADROTOR_0_79KG, drag_per_s=k)
    dm = discretize(model, np.zeros(6), np.zeros(3), dt)
    ek = np.exp(-k * dt)
    a1 = np.array([[1.0, (1 - ek) / k], [0.0, ek]])
    b1 = np.array([[(dt - (1 - ek) / k) / k], [(1 - ek) / k]])
    np.testing.assert_allclose(dm.A, np.kron(a1, np.eye(3)), atol=1e-14)
    np.testing.assert_allclose(dm.B, np.kron(b1, np.eye(3)), atol=1e-14)


@settings(max_examples=30, **HYP)
@given(seed=st.integers(0, 2**32 - 1))
def test_zoh_matches_scipy_cont2discrete(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 6)), int(rng.integers(1, 4))
    a_c, b_c, e_c = rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=n)
    dt = float(rng.uniform(0.001, 0.5))
    a, b, e = zoh(a_c, b_c, e_c, dt)
    ad, bd, *_ = scipy.signal.cont2discrete((a_c, np.column_stack([b_c, e_c]), np.eye(n),
                                             np.zeros((n, m + 1))), dt, method="zoh")
    np.testing.assert_allclose(a, ad, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b, bd[:, :m], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(e, bd[:, m], rtol=1e-10, atol=1e-12)


def _rk4(f, x, u, h):
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


@settings(max_examples=60, **HYP)
@given(seed=st.integers(0, 2**32 - 1), dt=st.sampled_from([0.005, 0.02, 0.1, 0.3]))
def test_skid_steer_rk4_jacobians_match_finite_differences(seed, dt):
    model = SkidSteer(SKID_STEER_50KG)
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.uniform(-5, 5, size=2), rng.uniform(-np.pi, np.pi, size=1),
                        rng.uniform(-10, 10, size=2)])
    u = np.array([rng.uniform(-2, 2), rng.uniform(-1.5, 1.5)])
    x_next, a, b = rk4_with_jacobians(model, x, u, dt)
    np.testing.assert_allclose(x_next, _rk4(model.f, x, u, dt), rtol=1e-14, atol=1e-14)
    eps = 1e-6
    a_fd = np.column_stack([(_rk4(model.f, x + eps * e, u, dt) - _rk4(model.f, x - eps * e, u,
                                                                      dt)) / (2 * eps)
                            for e in np.eye(5)])
    b_fd = np.column_stack([(_rk4(model.f, x, u + eps * e, dt) - _rk4(model.f, x, u - eps * e,
                                                                      dt)) / (2 * eps)
                            for e in np.eye(2)])
    np.testing.assert_allclose(a, a_fd, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(b, b_fd, rtol=1e-6, atol=1e-8)


def test_rk4_jacobian_is_not_the_euler_one():
    """Power check: at dt = 0.1 the RK4 Jacobian differs from I + dt A_c by far more than the
    finite-difference tolerance used above."""
    model = SkidSteer(SKID_STEER_50KG)
    x = np.array([0.0, 0.0, 0.7, 5.0, 6.0])
    u = np.array([1.0, 0.3])
    _, a, _ = rk4_with_jacobians(model, x, u, 0.1)
    ac, _ = model.jacobians(x, u)
    assert np.abs(a - (np.eye(5) + 0.1 * ac)).max() > 1e-2


def test_version_linear_model_constant():
    d = Discretizer(QuadrotorTranslational(QUADROTOR_0_79KG), 0.01)
    v0 = d.version
    for x in np.random.default_rng(1).normal(size=(5, 6)):
        d.linearize(x, np.array([0, 0, -G_M_S2]))
    assert d.version == v0


def test_version_nonlinear_bumps_only_when_ab_change():
    model = SkidSteer(SKID_STEER_50KG)
    d = Discretizer(model, 0.02)
    x = np.array([0.0, 0.0, 0.3, 4.0, 5.0])
    u = np.array([0.5, 0.1])
    d.linearize(x, u)
    v1 = d.version
    d.linearize(x, u)
    assert d.version == v1                                   # same point: same (A, B)
    d.linearize(x + np.array([3.0, -2.0, 0, 0, 0]), u)       # translation: (A, B) unchanged
    dm_t = d.linearize(x + np.array([3.0, -2.0, 0, 0, 0]), u)
    np.testing.assert_array_equal(dm_t.A, rk4_with_jacobians(model, x, u, 0.02)[1])
    assert d.version == v1
    d.linearize(x + np.array([0, 0, 0.5, 0, 0]), u)                    # heading: A changes
    assert d.version == v1 + 1
    d.linearize(x + np.array([0, 0, 0.5, 0, 0]), u)
    assert d.version == v1 + 1
    d.linearize(x + np.array([0, 0, 0.5, 1.0, 0]), u)                  # wheel speed: A changes
    assert d.version == v1 + 2


def test_discretizer_rejects_bad_dt():
    for dt in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="dt_s"):
            Discretizer(SkidSteer(SKID_STEER_50KG), dt)
