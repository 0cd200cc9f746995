"""Facade details behind the acceptance points: the model correction (rho^, u_c), reference
padding, non-box input rows, and what ``delta_x`` / ``delta_u`` report in each tightening."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2, norm

from repc_companion.control.constraints import Polytope
from repc_companion.control.correction import ModelCorrection
from repc_companion.control.robust_epc import Estimate, RobustEPC
from repc_companion.vehicle import QUADROTOR_0_79KG

from ._ctl import (
    G_M_S2,
    assert_u_close,
    belief_recursion,
    double_integrator_ab,
    independent_condensed,
    qp_reference,
    quad_model,
    quad_settings,
    riccati_gains,
)

COV = np.diag([1e-4] * 3 + [4e-4] * 3)


def _plant(s):
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    return a, b, e


def test_correction_enters_c_tilde_and_the_cost():
    """A learned input disturbance d: c~ = c0 + B d and u_c = -d (eq. 11). Hits equal quadprog
    on the independently built QP with both terms, and the loop rejects the disturbance."""
    s = quad_settings()
    ctrl = RobustEPC(quad_model(), s)
    a, b, e = _plant(s)
    d = np.array([0.8, -0.5, 0.6])                     # true (and learned) disturbance
    corr = ModelCorrection.from_input_disturbance(b, d)
    u_star = np.array([0, 0, -G_M_S2])
    x = np.zeros(6)
    target = np.array([1.0, 0.5, -0.5, 0, 0, 0])
    ref = np.tile(target, (s.horizon, 1))
    hits = 0
    for step in range(500):
        res = ctrl.step(Estimate(x, COV), ref, corr)
        if res.hit and step % 5 == 0:
            hits += 1
            mu0 = res.mu0
            c_tilde = a @ mu0 + b @ u_star + e - mu0 + b @ d
            gx_t = s.state_constraints.g[None] - res.delta_x[1:] @ np.abs(
                s.state_constraints.G).T
            gu_t = s.input_constraints.g[None] - res.delta_u @ np.abs(s.input_constraints.G).T
            H, h, G, g = independent_condensed(a, b, c_tilde, s.q, s.r, s.q, s.horizon,
                                               s.state_constraints.G, gx_t,
                                               s.input_constraints.G, gu_t, mu0, u_star, ref,
                                               -d)
            assert_u_close(res.u_sequence, qp_reference(H, h, G, g), f"step {step}")
        x = a @ x + b @ (res.u_applied + d) + e
    assert hits >= 60
    np.testing.assert_allclose(x, target, atol=2e-2)    # no steady-state error


def test_u_c_is_not_penalized():
    """With the disturbance compensated by u_c, hovering at the target costs nothing: the
    plan is exactly u = -d at every stage (without u_c the R weight would bias it)."""
    s = quad_settings()
    _a, b, _e = _plant(s)
    d = np.array([0.4, -0.3, 0.2])
    target = np.zeros(6)
    ref = np.tile(target, (s.horizon, 1))
    ctrl = RobustEPC(quad_model(), s)
    corr = ModelCorrection.from_input_disturbance(b, d)
    ctrl.step(Estimate(target, COV), ref, corr)              # miss: stored inline
    res = ctrl.step(Estimate(target, COV), ref, corr)
    assert res.hit
    np.testing.assert_allclose(res.u_sequence.reshape(-1, 3), np.tile(-d, (s.horizon, 1)),
                               atol=1e-9)
    # Control: the same disturbance without u_c (rho^ only) gives a biased plan.
    ctrl2 = RobustEPC(quad_model(), s)
    for _ in range(2):
        res2 = ctrl2.step(Estimate(target, COV), ref, ModelCorrection(b @ d, np.zeros(3)))
    assert res2.hit
    assert np.abs(res2.u_sequence.reshape(-1, 3)[0] + d).max() > 1e-3


def test_short_and_one_dimensional_references_are_padded():
    s = quad_settings()
    x = np.array([0, 0, 0, 0.2, 0, 0.0])
    full = np.tile([1.0, 0, 0, 0, 0, 0], (s.horizon, 1))
    r_full = RobustEPC(quad_model(), s).step(Estimate(x, COV), full)
    r_1d = RobustEPC(quad_model(), s).step(Estimate(x, COV), full[0])
    short = full[:3].copy()
    r_short = RobustEPC(quad_model(), s).step(Estimate(x, COV), short)
    long_ = np.vstack([full, np.tile([9.0, 0, 0, 0, 0, 0], (10, 1))])
    r_long = RobustEPC(quad_model(), s).step(Estimate(x, COV), long_)
    for r in (r_1d, r_short, r_long):
        assert r.status == r_full.status
        np.testing.assert_allclose(r.u_sequence, r_full.u_sequence, atol=1e-12)


def test_non_box_input_rows_hits_equal_quadprog():
    """Input set = the box plus the inscribed tilt cone (general rows): hits equal quadprog."""
    box_g, box_l = QUADROTOR_0_79KG.input_constraint_rows()
    cone_g, cone_l = QUADROTOR_0_79KG.tilt_cone_rows(8)
    s = dataclasses.replace(quad_settings(), input_constraints=Polytope(
        np.vstack([box_g, cone_g]), np.concatenate([box_l, cone_l])))
    ctrl = RobustEPC(quad_model(), s)
    a, b, e = _plant(s)
    u_star = np.array([0, 0, -G_M_S2])
    x = np.zeros(6)
    hits = 0
    cone_active = False
    for step in range(120):
        ref = np.tile([4.0, 3.0, 0, 0, 0, 0], (s.horizon, 1))
        res = ctrl.step(Estimate(x, COV), ref)
        assert np.all(np.isfinite(res.u_applied))
        if res.hit:
            hits += 1
            gx_t = s.state_constraints.g[None] - res.delta_x[1:] @ np.abs(
                s.state_constraints.G).T
            gu_t = s.input_constraints.g[None] - res.delta_u @ np.abs(s.input_constraints.G).T
            H, h, G, g = independent_condensed(a, b, a @ res.mu0 + b @ u_star + e - res.mu0,
                                               s.q, s.r, s.q, s.horizon,
                                               s.state_constraints.G, gx_t,
                                               s.input_constraints.G, gu_t, res.mu0, u_star,
                                               ref, np.zeros(3))
            u_ref = qp_reference(H, h, G, g)
            assert_u_close(res.u_sequence, u_ref, f"step {step}")
            u0 = u_ref[:3] + u_star
            cone_active |= bool(np.any(cone_g @ u0 >= gu_t[0, 6:] - 1e-9))
        x = a @ x + b @ res.u_applied + e
    assert hits >= 60 and cone_active, (hits, cone_active)


def _tube(s, cov):
    a, b, _ = _plant(s)
    gains = riccati_gains(a, b, s.q, s.r, s.horizon)
    sig = belief_recursion([a - b @ k for k in gains], cov, s.process_noise, s.meas_matrix,
                           s.meas_noise)
    var_u = np.array([np.diag(gains[k] @ sig[k] @ gains[k].T) for k in range(s.horizon)])
    return np.diagonal(sig, axis1=1, axis2=2), var_u


def test_box_mode_reports_the_applied_bounds():
    """tightening='box': delta_x = sqrt(chi2_n diag Sigma_k) (eq. 7), delta_u by eq. 8."""
    s = quad_settings(tube="paper")
    res = RobustEPC(quad_model(), s).step(Estimate(np.zeros(6), COV),
                                          np.tile([1.0, 0, 0, 0, 0, 0], (25, 1)))
    var_x, var_u = _tube(s, COV)
    lvl = chi2.ppf(1 - s.alpha, 6)
    np.testing.assert_allclose(res.delta_x, np.sqrt(lvl * var_x), rtol=1e-8)
    np.testing.assert_allclose(res.delta_u, np.sqrt(lvl * var_u), rtol=1e-8)


def test_marginal_mode_reports_the_applied_bounds():
    """tightening='marginal' on box rows tightens each row by z sqrt(Sigma_ii) (z =
    Phi^-1(1 - alpha)); the reported delta_x/delta_u (telemetry 'tube') must be that bound,
    not sqrt(z Sigma_ii)."""
    s = quad_settings(tightening="marginal", tube="paper")
    res = RobustEPC(quad_model(), s).step(Estimate(np.zeros(6), COV),
                                          np.tile([1.0, 0, 0, 0, 0, 0], (25, 1)))
    var_x, var_u = _tube(s, COV)
    z = norm.ppf(1 - s.alpha)
    np.testing.assert_allclose(res.delta_x, z * np.sqrt(var_x), rtol=1e-8)
    np.testing.assert_allclose(res.delta_u, z * np.sqrt(var_u), rtol=1e-8)


def test_marginal_mode_tightens_by_the_normal_quantile():
    """Whatever is reported, the QP of marginal mode uses z sqrt(g' Sigma_k g): a plan pushed
    against the velocity bound stays below vmax - z sqrt(Sigma_k,vv) at every stage and touches
    it (with the box's chi2 level the gap would be 3.5 / 1.6 times larger)."""
    s = quad_settings(tightening="marginal")
    ctrl = RobustEPC(quad_model(), s)
    a, b, e = _plant(s)
    cov = np.diag([1e-6] * 3 + [1e-6] * 3)
    x = np.array([0, 0, 0, 0.9, 0, 0.0])
    ref = np.tile([0.0, 0, 0, 3.0, 0, 0], (25, 1))
    ctrl.step(Estimate(x, cov), ref)
    res = ctrl.step(Estimate(x, cov), ref)
    assert res.hit
    var_x, _ = _tube(s, cov)
    z = norm.ppf(1 - s.alpha)
    u_star = np.array([0, 0, -G_M_S2])
    mu, slack = res.mu0.copy(), []
    for k in range(s.horizon):
        mu = a @ mu + b @ (res.u_sequence[3 * k:3 * k + 3] + u_star) + e
        slack.append(1.0 - z * np.sqrt(var_x[k + 1, 3]) - mu[3])
    assert min(slack) >= -1e-7 and min(slack) <= 1e-7, slack


def test_measurement_noise_of_the_estimate_drives_the_tube():
    """The VO measurement covariance of each cycle (Estimate.meas_cov) is the V of eq. 3:
    alternating V1, V2, V1 (cache invalidation of the fast propagator) always gives the
    independent recursion's bounds, and a worse sensor gives a wider tube."""
    c = np.hstack([np.eye(3), np.zeros((3, 3))])
    s = quad_settings(meas_matrix=c, meas_noise=1e-4, tube="paper")
    ctrl = RobustEPC(quad_model(), s)
    a, b, _ = _plant(s)
    gains = riccati_gains(a, b, s.q, s.r, s.horizon)
    lvl = chi2.ppf(1 - s.alpha, 6)
    widths = []
    for v in (1e-4, 1e-2, 1e-4, 3e-3):
        V = v * np.eye(3)
        res = ctrl.step(Estimate(np.zeros(6), COV, meas_cov=V),
                        np.tile([1.0, 0, 0, 0, 0, 0], (25, 1)))
        sig = belief_recursion([a - b @ k for k in gains], COV, s.process_noise, c, V)
        np.testing.assert_allclose(res.delta_x, np.sqrt(lvl * np.diagonal(sig, axis1=1,
                                                                           axis2=2)), rtol=1e-8)
        widths.append(res.delta_x[-1, 0])
    assert widths[1] > widths[3] > widths[0] == pytest.approx(widths[2], rel=1e-12)


def test_dare_terminal_weight():
    """terminal='dare': the ancillary gains are all the DARE gain and the QP's terminal weight
    is the DARE P (hits equal quadprog with Q_N = P)."""
    import scipy.linalg

    # Position-only measurement: avoids the RECOVERY ratchet of BUGS.md #10 in this loop.
    s = quad_settings(terminal="dare", tube="paper",
                      meas_matrix=np.hstack([np.eye(3), np.zeros((3, 3))]))
    ctrl = RobustEPC(quad_model(), s)
    a, b, e = _plant(s)
    p = scipy.linalg.solve_discrete_are(a, b, s.q, s.r)
    k_dare = np.linalg.solve(s.r + b.T @ p @ b, b.T @ p @ a)
    u_star = np.array([0, 0, -G_M_S2])
    x = np.array([0, 0, 0, 0.5, 0, 0.0])
    ref = np.tile([2.0, 1.0, 0, 0, 0, 0], (25, 1))
    hits = 0
    for _ in range(60):
        res = ctrl.step(Estimate(x, COV), ref)
        if res.hit:
            hits += 1
            gx_t = s.state_constraints.g[None] - res.delta_x[1:] @ np.abs(
                s.state_constraints.G).T
            gu_t = s.input_constraints.g[None] - res.delta_u @ np.abs(s.input_constraints.G).T
            H, h, G, g = independent_condensed(a, b, a @ res.mu0 + b @ u_star + e - res.mu0,
                                               s.q, s.r, p, s.horizon, s.state_constraints.G,
                                               gx_t, s.input_constraints.G, gu_t, res.mu0,
                                               u_star, ref, np.zeros(3))
            assert_u_close(res.u_sequence, qp_reference(H, h, G, g), "dare terminal")
            gains_tube = np.broadcast_to(k_dare, (25, 3, 6))
            sig = belief_recursion([a - b @ k for k in gains_tube], COV, s.process_noise,
                                   s.meas_matrix, s.meas_noise)
            np.testing.assert_allclose(res.delta_u, np.sqrt(chi2.ppf(1 - s.alpha, 6) * np.array(
                [np.diag(k_dare @ sig[k] @ k_dare.T) for k in range(25)])), rtol=1e-7)
        x = a @ x + b @ res.u_applied + e
    assert hits >= 30


def test_quadrotor_with_drag_hits_equal_quadprog():
    """Linear drag k: exact ZOH (A, B analytic), hover u* unchanged; hits equal quadprog."""
    from repc_companion.vehicle import QuadrotorTranslational

    k, dt = 0.35, 0.01
    model = QuadrotorTranslational(QUADROTOR_0_79KG, drag_per_s=k)
    s = quad_settings(meas_matrix=np.hstack([np.eye(3), np.zeros((3, 3))]))
    ctrl = RobustEPC(model, s)
    ek = np.exp(-k * dt)
    a = np.kron(np.array([[1.0, (1 - ek) / k], [0.0, ek]]), np.eye(3))
    b = np.kron(np.array([[(dt - (1 - ek) / k) / k], [(1 - ek) / k]]), np.eye(3))
    e = b @ np.array([0, 0, G_M_S2])
    u_star = np.array([0, 0, -G_M_S2])
    x = np.zeros(6)
    hits = 0
    for step in range(80):
        ref = np.tile([3.0, 1.0, -1.0, 0, 0, 0], (s.horizon, 1))
        res = ctrl.step(Estimate(x, COV), ref)
        if res.hit and step % 2 == 0:
            hits += 1
            gx_t = s.state_constraints.g[None] - res.delta_x[1:] @ np.abs(
                s.state_constraints.G).T
            gu_t = s.input_constraints.g[None] - res.delta_u @ np.abs(s.input_constraints.G).T
            H, h, G, g = independent_condensed(a, b, a @ res.mu0 + b @ u_star + e - res.mu0,
                                               s.q, s.r, s.q, s.horizon,
                                               s.state_constraints.G, gx_t,
                                               s.input_constraints.G, gu_t, res.mu0, u_star,
                                               ref, np.zeros(3))
            assert_u_close(res.u_sequence, qp_reference(H, h, G, g), f"drag step {step}")
        x = a @ x + b @ res.u_applied + e
    assert hits >= 25


def test_model_correction_constructors():
    a, b = double_integrator_ab(0.01, 3)
    d = np.array([0.3, -0.2, 0.5])
    c1 = ModelCorrection.from_input_disturbance(b, d)
    np.testing.assert_allclose(c1.rho_hat, b @ d)
    np.testing.assert_allclose(c1.u_comp, -d)
    c2 = ModelCorrection.from_residual(b, b @ d)
    np.testing.assert_allclose(c2.u_comp, -d, rtol=1e-9)
    np.testing.assert_allclose(c2.rho_hat, b @ d)
    # A residual B cannot explain still enters c~ in full; only the explainable part is
    # compensated.
    rho = b @ d + np.array([1e-3, 0, 0, 0, 0, 0])
    c3 = ModelCorrection.from_residual(b, rho)
    np.testing.assert_allclose(c3.rho_hat, rho)
    lsq = np.linalg.lstsq(b, rho, rcond=None)[0]
    np.testing.assert_allclose(c3.u_comp, -lsq)
    assert c1.is_finite() and not ModelCorrection(np.full(6, np.nan), np.zeros(3)).is_finite()
    z = ModelCorrection.zero(6, 3)
    assert not z.rho_hat.any() and not z.u_comp.any()
    del a


def _assert_hit_is_qp_with_bounds(s, ctrl, res, ref, dx, du, label, check_h):
    """The hit equals quadprog on the QP rebuilt independently with the state bounds
    ``dx`` (N+1, n) and input bounds ``du`` (N, m) (box rows: g - |G| delta), and the
    controller's last QP has exactly those limits (and, with ``check_h``, that h)."""
    a, b, e = _plant(s)
    u_star = np.array([0, 0, -G_M_S2])
    gx_t = s.state_constraints.g[None] - dx[1:] @ np.abs(s.state_constraints.G).T
    gu_t = s.input_constraints.g[None] - du @ np.abs(s.input_constraints.G).T
    H, h, G, g = independent_condensed(a, b, a @ res.mu0 + b @ u_star + e - res.mu0, s.q, s.r,
                                       s.q, s.horizon, s.state_constraints.G, gx_t,
                                       s.input_constraints.G, gu_t, res.mu0, u_star, ref,
                                       np.zeros(3))
    assert_u_close(res.u_sequence, qp_reference(H, h, G, g), label)
    np.testing.assert_allclose(ctrl.last_qp[1], g, rtol=1e-9, atol=1e-9)
    if check_h:
        np.testing.assert_allclose(ctrl.last_qp[0], h, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("tightening", ["box", "marginal"])
def test_projection_offset_tightens_marginal_rows(tightening):
    """x0 beyond the tightened stage-0 set is projected (eq. 19) but the state stays there:
    the marginal tightening also subtracts max(0, g_j^T e_k), e_{k+1} = (A - B K_k) e_k from
    e_0 = x0 - mu0 (BUGS.md #15b); the box tightening is the paper's (no such term). The
    hit is quadprog on the QP rebuilt with exactly those limits."""
    s = quad_settings(tightening=tightening)
    ctrl = RobustEPC(quad_model(), s)
    x = np.array([0, 0, 0, 0.99, -0.99, 0.0])   # both beyond 1 - delta_0
    ref = np.tile([0.0, 0, 0, 3.0, -3.0, 0], (25, 1))
    ctrl.step(Estimate(x, COV), ref)
    res = ctrl.step(Estimate(x, COV), ref)
    assert res.hit
    e0 = x - res.mu0
    assert e0[3] > 0.01 and e0[4] < -0.01 and np.all(e0[[0, 1, 2, 5]] == 0)
    var_x, var_u = _tube(s, COV)
    k = np.sqrt(chi2.ppf(1 - s.alpha, 6)) if tightening == "box" else norm.ppf(1 - s.alpha)
    dx = k * np.sqrt(var_x)
    dx[1] = np.maximum(dx[1], dx[0])
    a, b, _ = _plant(s)
    G, g = s.state_constraints.G, s.state_constraints.g
    margin = np.zeros((s.horizon, G.shape[0]))
    if tightening == "marginal":
        e = e0
        for j, kk in enumerate(riccati_gains(a, b, s.q, s.r, s.horizon)):
            e = (a - b @ kk) @ e
            margin[j] = np.maximum(G @ e, 0.0)
        # it is the +v_n and -v_e rows that get it, by about the offset
        assert margin[0].max() > 0.9 * abs(e0[3])
    gx_t = g[None] - dx[1:] @ np.abs(G).T - margin
    gu_t = s.input_constraints.g[None] - k * np.sqrt(var_u) @ np.abs(s.input_constraints.G).T
    u_star = np.array([0, 0, -G_M_S2])
    e_c = _plant(s)[2]
    H, h, Gq, gq = independent_condensed(
        a, b, a @ res.mu0 + b @ u_star + e_c - res.mu0, s.q, s.r, s.q, s.horizon, G, gx_t,
        s.input_constraints.G, gu_t, res.mu0, u_star, ref, np.zeros(3))
    assert_u_close(res.u_sequence, qp_reference(H, h, Gq, gq), f"{tightening} projected")
    np.testing.assert_allclose(ctrl.last_qp[1], gq, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("tightening", ["box", "marginal"])
@pytest.mark.parametrize("meas", ["full", "position"])
def test_monotone_tube_is_the_running_maximum(tightening, meas):
    """tube='monotone' (a BUGS.md #10 fix option): reported state and input bounds are the
    running maximum over the stages of the eq. 3/7/8 bounds (scale sqrt(chi2_n) for box, z for
    marginal), and the QP's tightened limits use exactly those bounds."""
    kw = {} if meas == "full" else dict(meas_matrix=np.hstack([np.eye(3), np.zeros((3, 3))]))
    s = quad_settings(tightening=tightening, tube="monotone", **kw)
    ctrl = RobustEPC(quad_model(), s)
    x = np.array([0, 0, 0, 0.9, 0, 0.0])
    ref = np.tile([0.0, 0, 0, 3.0, 0, 0], (25, 1))
    ctrl.step(Estimate(x, COV), ref)
    res = ctrl.step(Estimate(x, COV), ref)
    assert res.hit
    var_x, var_u = _tube(s, COV)
    k = np.sqrt(chi2.ppf(1 - s.alpha, 6)) if tightening == "box" else norm.ppf(1 - s.alpha)
    dx = np.maximum.accumulate(k * np.sqrt(var_x), axis=0)
    du = np.maximum.accumulate(k * np.sqrt(var_u), axis=0)
    np.testing.assert_allclose(res.delta_x, dx, rtol=1e-8)
    np.testing.assert_allclose(res.delta_u, du, rtol=1e-8)
    assert np.all(np.diff(res.delta_x, axis=0) >= 0) and np.all(np.diff(res.delta_u, axis=0) >= 0)
    # The hit is the QP with these limits (box rows: g - |G| delta).
    _assert_hit_is_qp_with_bounds(s, ctrl, res, ref, dx, du, "monotone tube", check_h=False)
    # The envelope matters here (the paper's tube shrinks somewhere), so this can fail.
    if meas == "full":
        assert np.any(dx > k * np.sqrt(var_x) * (1 + 1e-6))


@pytest.mark.parametrize("tightening", ["box", "marginal"])
@pytest.mark.parametrize("meas", ["full", "position"])
def test_anchored_tube_default(meas, tightening):
    """tube='anchored' (the default since the BUGS.md #10 fix): only the stage-1 state bound
    is raised to the stage-0 bound, delta_x[1] = max(delta_x[1], delta_x[0]); every other
    stage and the input bounds are eq. 3/7/8; the hit is the QP with those limits."""
    kw = {} if meas == "full" else dict(meas_matrix=np.hstack([np.eye(3), np.zeros((3, 3))]))
    s = quad_settings(tightening=tightening, **kw)
    assert s.tube == "anchored"
    ctrl = RobustEPC(quad_model(), s)
    x = np.array([0, 0, 0, 0.9, 0, 0.0])
    ref = np.tile([0.0, 0, 0, 3.0, 0, 0], (25, 1))
    ctrl.step(Estimate(x, COV), ref)
    res = ctrl.step(Estimate(x, COV), ref)
    assert res.hit
    var_x, var_u = _tube(s, COV)
    k = np.sqrt(chi2.ppf(1 - s.alpha, 6)) if tightening == "box" else norm.ppf(1 - s.alpha)
    dx = k * np.sqrt(var_x)
    dx[1] = np.maximum(dx[1], dx[0])
    du = k * np.sqrt(var_u)
    np.testing.assert_allclose(res.delta_x, dx, rtol=1e-8)
    np.testing.assert_allclose(res.delta_u, du, rtol=1e-8)
    # The QP actually solved this cycle has exactly these limits (row by row, not only where
    # a row happens to be active).
    _assert_hit_is_qp_with_bounds(s, ctrl, res, ref, dx, du, "anchored tube", check_h=True)
