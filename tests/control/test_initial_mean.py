"""Acceptance point 4: the initial mean of eq. 19 and the recovery case."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from repc_companion.control.constraints import Polytope
from repc_companion.control.robust_epc import Estimate, RobustEPC, Status
from repc_companion.vehicle import QUADROTOR_0_79KG

from ._ctl import qp_reference, quad_model, quad_settings

HYP = dict(derandomize=True, deadline=None)
VMAX = 1.0
REF = np.tile([2.0, -1.0, 0.5, 0.0, 0.0, 0.0], (25, 1))

_BOX = {}


def _box_ctrl():
    if "c" not in _BOX:
        _BOX["s"] = quad_settings(vmax=VMAX)
        _BOX["c"] = RobustEPC(quad_model(), _BOX["s"])
    return _BOX["s"], _BOX["c"]


def _delta0(s, cov):
    return np.sqrt(chi2.ppf(1 - s.alpha, s.n) * np.diag(cov))


@settings(max_examples=80, **HYP)
@given(seed=st.integers(0, 2**32 - 1), case=st.sampled_from(["inside", "between", "outside"]))
def test_eq19_box(seed, case):
    """Velocity box: inside the tightened box mu0 = x0; between tightened and nominal mu0 =
    clip(x0) onto the tightened box (positions untouched); outside -> RECOVERY, finite command
    that decelerates the violating axis."""
    s, ctrl = _box_ctrl()
    rng = np.random.default_rng(seed)
    sd_v = rng.uniform(0.01, 0.08, size=3)
    cov = np.diag(np.concatenate([rng.uniform(1e-5, 1e-3, size=3), sd_v**2]))
    d0 = _delta0(s, cov)[3:]
    lim_t = VMAX - d0
    x0 = np.concatenate([rng.uniform(-3, 3, size=3), np.zeros(3)])
    for i in range(3):
        x0[3 + i] = rng.uniform(-1, 1) * lim_t[i] * 0.99
    axis = int(rng.integers(0, 3))
    sign = rng.choice([-1.0, 1.0])
    if case == "between":
        x0[3 + axis] = sign * rng.uniform(lim_t[axis] + 1e-6, VMAX - 1e-9)
    elif case == "outside":
        x0[3 + axis] = sign * rng.uniform(VMAX + 1e-6, VMAX + 0.5)
    res = ctrl.step(Estimate(x0, cov), REF)
    assert np.all(np.isfinite(res.u_applied)) and res.u_applied.shape == (3,)
    if case == "inside":
        np.testing.assert_array_equal(res.mu0, x0)
        assert res.status in (Status.OK, Status.INTERMEDIATE)
    elif case == "between":
        expected = x0.copy()
        expected[3:] = np.clip(x0[3:], -lim_t, lim_t)
        np.testing.assert_allclose(res.mu0, expected, rtol=0, atol=1e-12)
        assert abs(res.mu0[3 + axis]) == np.float64(lim_t[axis]) or \
            abs(abs(res.mu0[3 + axis]) - lim_t[axis]) < 1e-12
        assert res.status in (Status.OK, Status.INTERMEDIATE)
    else:
        assert res.status == Status.RECOVERY, res
        assert not res.hit and res.controller_index == -1
        assert res.u_sequence is not None and np.all(np.isfinite(res.u_sequence))
        # Recovery pushes the violating velocity back towards the set.
        u_dev = res.u_applied - ctrl.model.nominal_input(x0)
        assert -sign * u_dev[axis] > 0, (x0, res.u_applied)


def _poly_settings():
    """A non-box velocity set: the box plus |v_n + v_e| <= 1.2 (a chamfered square)."""
    rows = [np.eye(6)[i] for i in (3, 4, 5)] + [-np.eye(6)[i] for i in (3, 4, 5)]
    diag = np.zeros(6)
    diag[[3, 4]] = 1.0
    rows += [diag, -diag]
    G = np.array(rows)
    g = np.concatenate([np.full(6, VMAX), [1.2, 1.2]])
    s = quad_settings()
    from dataclasses import replace
    return replace(s, state_constraints=Polytope(G, g))


_POLY = {}


@settings(max_examples=50, **HYP)
@given(seed=st.integers(0, 2**32 - 1))
def test_eq19_polytope_euclidean_projection(seed):
    """Non-box state set: x0 in the nominal but not the tightened set -> mu0 is the Euclidean
    projection onto the tightened polytope {G z <= g - |G| delta_0} (quadprog reference)."""
    if "c" not in _POLY:
        _POLY["s"] = _poly_settings()
        _POLY["c"] = RobustEPC(quad_model(), _POLY["s"])
    s, ctrl = _POLY["s"], _POLY["c"]
    G, g = s.state_constraints.G, s.state_constraints.g
    rng = np.random.default_rng(seed)
    cov = np.diag(np.concatenate([np.full(3, 1e-4), rng.uniform(0.01, 0.06, size=3) ** 2]))
    g0 = g - np.abs(G) @ _delta0(s, cov)
    # Draw x0 in the nominal set, outside the tightened one (near the chamfer mostly).
    for _ in range(1000):
        x0 = np.concatenate([rng.uniform(-1, 1, size=3), rng.uniform(-VMAX, VMAX, size=3)])
        if rng.random() < 0.7:
            x0[3:5] = np.sign(rng.normal(size=2)) * rng.uniform(0.5, 0.75, size=2)
            x0[4] = np.sign(x0[3]) * abs(x0[4])
        if np.all(G @ x0 <= g) and not np.all(G @ x0 <= g0):
            break
    else:
        raise AssertionError("no sample")
    res = ctrl.step(Estimate(x0, cov), REF)
    proj = qp_reference(np.eye(6), -x0, G, g0)
    assert np.all(G @ proj <= g0 + 1e-12)
    np.testing.assert_allclose(res.mu0, proj, atol=1e-7)
    assert res.status in (Status.OK, Status.INTERMEDIATE)
    assert np.all(np.isfinite(res.u_applied))


def test_eq19_polytope_projection_differs_from_clip():
    """On the chamfer the projection moves both coordinates (a per-axis clip would not)."""
    s = _poly_settings()
    ctrl = RobustEPC(quad_model(), s)
    cov = np.diag([1e-4] * 3 + [0.02**2] * 3)
    x0 = np.array([0, 0, 0, 0.6, 0.59, 0.0])      # v_n + v_e = 1.19 <= 1.2, not tightened
    res = ctrl.step(Estimate(x0, cov), REF)
    G, g = s.state_constraints.G, s.state_constraints.g
    g0 = g - np.abs(G) @ _delta0(s, cov)
    proj = qp_reference(np.eye(6), -x0, G, g0)
    np.testing.assert_allclose(res.mu0, proj, atol=1e-7)
    assert res.mu0[3] < x0[3] and res.mu0[4] < x0[4]
    np.testing.assert_allclose(x0[3] - res.mu0[3], x0[4] - res.mu0[4], atol=1e-9)


def test_recovery_returns_into_the_set():
    """From 0.3 m/s beyond the limit the recovery/intermediate controller brings the velocity
    inside the nominal set within 0.5 s and Robust EPC takes over (hits)."""
    s = quad_settings()
    ctrl = RobustEPC(quad_model(), s)
    from ._ctl import G_M_S2, double_integrator_ab
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    x = np.array([0, 0, 0, VMAX + 0.3, 0, 0.0])
    statuses = []
    for _ in range(60):
        res = ctrl.step(Estimate(x, 1e-6 * np.eye(6)), np.tile([20.0, 0, 0, 0, 0, 0], (25, 1)))
        statuses.append(res.status)
        x = a @ x + b @ res.u_applied + e
    assert statuses[0] == Status.RECOVERY
    first_inside = statuses.index(next(st_ for st_ in statuses if st_ != Status.RECOVERY))
    assert first_inside <= 50, statuses
    assert statuses[-1] == Status.OK and abs(x[3]) <= VMAX
    lo, hi = QUADROTOR_0_79KG.input_bounds_ned_m_s2()
    assert np.all(res.u_applied >= lo - 1e-12) and np.all(res.u_applied <= hi + 1e-12)


_RATCHET = [
    pytest.param(4e-4, "full", id="full-state-meas-cov-above-V"),
    pytest.param(4e-4, "position", id="position-meas"),
    pytest.param(1e-5, "full", id="full-state-small-cov"),
]


@pytest.mark.parametrize("cov_v,meas", _RATCHET)
def test_noise_free_loop_stays_in_the_nominal_set(cov_v, meas):
    """Product settings, a 20 m waypoint behind the 1 m/s velocity limit, no noise at all,
    the estimator reporting a constant covariance: the vehicle must never leave the nominal
    set (no RECOVERY) - constraint satisfaction may not depend on luck when nothing is random."""
    from ._ctl import G_M_S2, double_integrator_ab

    kw = {} if meas == "full" else dict(meas_matrix=np.hstack([np.eye(3), np.zeros((3, 3))]))
    s = quad_settings(**kw)
    ctrl = RobustEPC(quad_model(), s)
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    cov = np.diag([1e-4] * 3 + [cov_v] * 3)
    x = np.array([0, 0, 0, 0.5, 0, 0.0])
    v_max_seen, recoveries = 0.0, 0
    for _ in range(300):
        res = ctrl.step(Estimate(x, cov), np.tile([20.0, 0, 0, 0, 0, 0], (25, 1)))
        recoveries += res.status == Status.RECOVERY
        x = a @ x + b @ res.u_applied + e
        v_max_seen = max(v_max_seen, abs(x[3]))
    assert v_max_seen <= VMAX + 1e-9 and recoveries == 0, (
        f"max |v| {v_max_seen:.4f} > {VMAX}, {recoveries} RECOVERY cycles of 300; "
        f"delta_x[0] {res.delta_x[0, 3]:.4f} vs delta_x[1] {res.delta_x[1, 3]:.4f}")


@pytest.mark.parametrize("dist", [
    100.0, 1000.0,
    1e4,
])
def test_distant_waypoint_does_not_buy_constraint_violation(dist):
    """A waypoint `dist` metres away, noise free, starting at rest: the tightened QP is always
    feasible, so the intermediate (soft) controller must not trade velocity-limit violations
    for tracking; the vehicle cruises at the limit and never needs RECOVERY."""
    from ._ctl import G_M_S2, double_integrator_ab

    s = quad_settings(meas_matrix=np.hstack([np.eye(3), np.zeros((3, 3))]))
    ctrl = RobustEPC(quad_model(), s)
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    x = np.array([0, 0, 0, 0.5, 0, 0.0])
    v_max_seen, statuses = 0.0, []
    for _ in range(200):
        res = ctrl.step(Estimate(x, 1e-6 * np.eye(6)), np.tile([dist, 0, 0, 0, 0, 0], (25, 1)))
        statuses.append(res.status)
        x = a @ x + b @ res.u_applied + e
        v_max_seen = max(v_max_seen, float(np.abs(x[3:]).max()))
    assert v_max_seen <= VMAX + 1e-6 and Status.RECOVERY not in statuses, (
        f"max |v| {v_max_seen:.3f} m/s (limit {VMAX}), {statuses.count(Status.RECOVERY)} "
        f"RECOVERY cycles of 200")


def test_eq19_marginal_tightening_projection():
    """tightening='marginal': the stage-0 set is g - z sqrt(g' Sigma_0 g); x0 between it and
    the nominal set is clipped onto it, x0 inside is kept."""
    from scipy.stats import norm

    s = quad_settings(tightening="marginal")
    ctrl = RobustEPC(quad_model(), s)
    cov = np.diag([1e-4] * 3 + [0.05**2, 0.03**2, 0.04**2])
    lim = VMAX - norm.ppf(1 - s.alpha) * np.sqrt(np.diag(cov)[3:])
    x0 = np.array([0.3, 0.2, -0.1, lim[0] + 0.01, -(lim[1] + 0.005), 0.5 * lim[2]])
    res = ctrl.step(Estimate(x0, cov), REF)
    expected = x0.copy()
    expected[3:] = np.clip(x0[3:], -lim, lim)
    np.testing.assert_allclose(res.mu0, expected, atol=1e-12)
    x_in = x0.copy()
    x_in[3:] = 0.99 * np.clip(x0[3:], -lim, lim)
    np.testing.assert_array_equal(ctrl.step(Estimate(x_in, cov), REF).mu0, x_in)
