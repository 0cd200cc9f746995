"""Acceptance point 3: Monte Carlo violation frequencies of the tightened constraints.

The stochastic system (stated exactly, because the guarantee depends on it):

    x_{k+1} = A x_k + B u^S_k + w_k,   w_k ~ N(0, W)  i.i.d.   (double integrator, dt = 0.1)
    u^S_k = u_k + u* - K_k (x_k - mu_k)                          (ancillary feedback, DESIGN 2.2)

and the controller is given the true covariance: in the closed loop the estimate is the exact
state (covariance 0); in the open-loop tube test the true initial state is N(x^, Sigma_0) with
Sigma_0 given to the controller. No measurement (V = 1e12: BUGS.md #2), so that
Sigma_k = (A - BK) Sigma (A - BK)' + W is the exact covariance of x_k - mu_k.

Tolerance: a binomial one, p_hat <= alpha + z sqrt(alpha (1 - alpha) / trials), z = 3.9
(one-sided 5e-5 per comparison; Bonferroni over the handful of rows/stages compared).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2, norm

from repc_companion.control.constraints import Polytope
from repc_companion.control.robust_epc import Estimate, RobustEPC
from repc_companion.control.settings import EPCSettings

from ._ctl import DoubleIntegrator, belief_recursion, double_integrator_ab, riccati_gains

Z = 3.9
# "No measurement" (p = 0) cannot be configured (BUGS.md #2): a measurement of the full state
# with variance 1e12 changes Sigma_k by a relative 1e-12 instead.
NO_MEAS_V = 1e12
W = np.diag([1e-5, 9e-4])          # velocity noise sd 0.03 m/s per step


def _settings(alpha, tightening, mode="robust-epc", vmax=1.0, umax=2.0):
    s = EPCSettings(
        2, 1, Polytope.box(2, {1: (-vmax, vmax)}), Polytope.box(1, {0: (-umax, umax)}),
        q=[4.0, 0.5], r=0.05, horizon=10, dt_s=0.1, alpha=alpha, tightening=tightening,
        process_noise=W, meas_noise=NO_MEAS_V,
        intermediate_horizon=10)
    return s.for_mode(mode)


def _binomial_bound(alpha, trials):
    return alpha + Z * np.sqrt(alpha * (1 - alpha) / trials)


def _closed_loop(s, steps, seed):
    """Receding-horizon loop; per-step violations of v <= vmax / -v <= vmax at x_{t+1},
    counted overall and on the steps where the plan's stage-1 mean sits on the tightened
    bound (the constraint is active)."""
    ctrl = RobustEPC(DoubleIntegrator(), s)
    a, b = double_integrator_ab(s.dt_s)
    rng = np.random.default_rng(seed)
    vmax = s.state_constraints.g[0]
    x = np.zeros(2)
    viol = np.zeros(2, int)
    active = np.zeros(2, int)
    viol_active = np.zeros(2, int)
    for t in range(steps):
        # A reference moving at 1.5 vmax, forward then backward: presses on +v, then -v.
        v_ref = 1.5 * vmax * (1.0 if (t // 400) % 2 == 0 else -1.0)
        stages = np.arange(1, s.horizon + 1)
        ref = np.column_stack([x[0] + stages * s.dt_s * v_ref, np.full(s.horizon, v_ref)])
        res = ctrl.step(Estimate(x, np.zeros((2, 2))), ref)
        assert np.all(np.isfinite(res.u_applied))
        u_dev = res.u_sequence[0]
        mu1_v = (a @ res.mu0 + b[:, 0] * u_dev)[1]
        tight = vmax - _stage1_velocity_delta(s)
        x = a @ x + b[:, 0] * res.u_applied[0] + rng.multivariate_normal(np.zeros(2), W)
        v = x[1]
        for j, (val, mu) in enumerate(((v, mu1_v), (-v, -mu1_v))):
            is_active = mu >= tight - 1e-6
            active[j] += is_active
            viol[j] += val > vmax
            viol_active[j] += (val > vmax) and is_active
    return viol, active, viol_active, ctrl


def _stage1_velocity_delta(s):
    """Stage-1 tightening of the velocity rows with Sigma_0 = 0, so Sigma_1 = W:
    z sqrt(W_vv) (marginal) or sqrt(chi2_2(alpha) W_vv) (box, eq. 7)."""
    if s.tightening == "marginal":
        return norm.ppf(1 - s.alpha) * np.sqrt(W[1, 1])
    return np.sqrt(chi2.ppf(1 - s.alpha, 2) * W[1, 1])


@pytest.mark.parametrize("tightening", ["marginal", "box"])
def test_closed_loop_violation_frequency_at_most_alpha(tightening):
    alpha, steps = 0.05, 4000
    viol, active, viol_active, ctrl = _closed_loop(_settings(alpha, tightening), steps, 5)
    freq = viol / steps
    freq_active = viol_active / np.maximum(active, 1)
    msg = (f"{tightening}: per-step violation frequency v<=: {freq[0]:.4f}, v>=: "
           f"{freq[1]:.4f} over {steps} steps; on active steps {freq_active[0]:.4f} "
           f"({active[0]}), {freq_active[1]:.4f} ({active[1]}); alpha {alpha}; stats "
           f"{ctrl.stats}")
    print(msg)
    assert np.all(active >= steps // 4), msg        # the bounds were really pushed against
    assert np.all(freq <= _binomial_bound(alpha, steps)), msg
    for j in range(2):
        assert freq_active[j] <= _binomial_bound(alpha, active[j]), msg
    if tightening == "marginal":
        # The per-row quantile is exact: active steps violate at rate alpha (power check).
        for j in range(2):
            assert freq_active[j] >= alpha - Z * np.sqrt(alpha * (1 - alpha) / active[j]), msg


def test_closed_loop_without_tightening_violates_often():
    """Negative control (non-robust EPC, same loop): the harness does see violations."""
    steps = 1200
    viol, active, viol_active, _ = _closed_loop(_settings(0.05, "box", mode="epc"), steps, 6)
    freq_active = viol_active / np.maximum(active, 1)
    assert np.all(freq_active > 0.3), (viol, active, viol_active)


@pytest.mark.parametrize("mode,tightening", [("robust-epc", "marginal"),
                                             ("robust-epc", "box"), ("epc", "box")])
def test_open_loop_tube_violation_frequency_per_stage(mode, tightening):
    """One plan (N = 10) executed open loop with the ancillary feedback K_k from a true initial
    state N(x^, Sigma_0): for every stage and every state and input row, the violation frequency
    over 20000 samples is <= alpha (binomial tolerance). For marginal tightening the rows that
    are active in the plan violate at alpha (exactness); without tightening at ~0.5."""
    alpha, ns = 0.05, 20000
    s = _settings(alpha, tightening, mode=mode, vmax=1.0, umax=1.0)
    ctrl = RobustEPC(DoubleIntegrator(), s)
    sigma0 = np.diag([1e-3, 4e-3])
    x_hat = np.array([0.0, 0.3])
    ref = np.tile([5.0, 0.0], (s.horizon, 1))
    ctrl.step(Estimate(x_hat, sigma0), ref)          # miss: solved inline and stored
    res = ctrl.step(Estimate(x_hat, sigma0), ref)
    assert res.hit, ctrl.stats
    np.testing.assert_array_equal(res.mu0, x_hat)
    a, b = double_integrator_ab(s.dt_s)
    gains = riccati_gains(a, b, s.q, s.r, s.horizon)
    sig = belief_recursion([a - b @ k for k in gains], sigma0, W, np.zeros((0, 2)), None)
    u = res.u_sequence.reshape(s.horizon, 1)
    rng = np.random.default_rng(17)
    x = rng.multivariate_normal(x_hat, sigma0, size=ns)
    mu = x_hat.copy()
    gx, gxl = s.state_constraints.G, s.state_constraints.g
    gu, gul = s.input_constraints.G, s.input_constraints.g
    report, bad, active_rates = [], [], []
    trials_bound = _binomial_bound(alpha, ns)
    for k in range(s.horizon):
        us = u[k] - (x - mu) @ gains[k].T              # (ns, 1), u* = 0
        mu_next = a @ mu + b @ u[k]
        x = x @ a.T + us @ b.T + rng.multivariate_normal(np.zeros(2), W, size=ns)
        for kind, vals, mean, lim, G in (("u", us, u[k], gul, gu), ("x", x, mu_next, gxl, gx)):
            freq = np.mean(vals @ G.T > lim, axis=0)
            cov = sig[k + 1] if kind == "x" else gains[k] @ sig[k] @ gains[k].T
            tight_active = _is_active(s, G, lim, cov, G @ mean)
            for j in range(G.shape[0]):
                report.append(f"{kind}{k}.{j}={freq[j]:.4f}{'*' if tight_active[j] else ''}")
                if freq[j] > trials_bound:
                    bad.append(report[-1])
                if tight_active[j]:
                    active_rates.append(freq[j])
        mu = mu_next
    msg = f"{mode}/{tightening} (alpha {alpha}, * = active in plan): " + " ".join(report)
    print(msg)
    assert active_rates, "no constraint active in the plan: the test has no power"
    if mode == "epc":
        assert bad and max(active_rates) > 0.3, msg
        return
    assert not bad, msg
    if tightening == "marginal":
        lo = alpha - Z * np.sqrt(alpha * (1 - alpha) / ns)
        assert min(active_rates) >= lo, msg


def _is_active(s, G, lim, cov, g_mean):
    """Rows whose plan value sits on the tightened limit (independent tightening, 1e-6)."""
    if s.uncertainty == "none":
        tight = lim
    elif s.tightening == "box":
        d = np.sqrt(chi2.ppf(1 - s.alpha, s.n) * np.diag(cov))
        tight = lim - np.abs(G) @ d
    else:
        tight = lim - norm.ppf(1 - s.alpha) * np.sqrt(np.einsum("ji,il,jl->j", G, cov, G))
    return g_mean >= tight - 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("alpha,tightening", [(0.02, "marginal"), (0.02, "box"),
                                              (0.1, "marginal")])
def test_closed_loop_violation_frequency_long(alpha, tightening):
    """The long version: 20000 closed-loop steps per case."""
    steps = 20000
    viol, active, viol_active, _ = _closed_loop(_settings(alpha, tightening), steps, 11)
    freq_active = viol_active / np.maximum(active, 1)
    msg = f"{tightening} alpha {alpha}: overall {viol / steps}, active {freq_active} ({active})"
    print(msg)
    assert np.all(viol / steps <= _binomial_bound(alpha, steps)), msg
    assert np.all(freq_active <= [_binomial_bound(alpha, a) for a in active]), msg


def _kf_loop(mode, steps, seed, fixed=None, **extra):
    """Product quadrotor (N = 25, |v| <= 1, alpha = 0.05, box tightening) in a loop with a
    Kalman filter on position-only measurements (the VO case): the controller gets the KF
    estimate and its true posterior covariance, meas_matrix/meas_noise/process_noise equal to
    the simulated ones. Returns the per-step frequency of |v_n| > 1 of the *true* state."""
    from ._ctl import G_M_S2, quad_model, quad_settings

    c = np.hstack([np.eye(3), np.zeros((3, 3))])
    w = np.diag([1e-8] * 3 + [1e-5] * 3)
    v = 1e-4 * np.eye(3)
    kw = dict(meas_matrix=c, meas_noise=v, process_noise=w, **extra)
    if fixed is not None:
        kw["fixed_delta_x"] = fixed
    s = quad_settings(**kw).for_mode(mode)
    ctrl = RobustEPC(quad_model(), s)
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    rng = np.random.default_rng(seed)
    x = np.zeros(6)
    xh = x.copy()
    p = np.diag([1e-4] * 3 + [1e-3] * 3)
    viol = 0
    for t in range(steps):
        target = 10.0 if (t // 1500) % 2 == 0 else -10.0
        res = ctrl.step(Estimate(xh, p), np.tile([target, 0, 0, 0, 0, 0], (25, 1)))
        u = res.u_applied
        x = a @ x + b @ u + e + rng.multivariate_normal(np.zeros(6), w)
        xp, pp = a @ xh + b @ u + e, a @ p @ a.T + w
        z = c @ x + rng.multivariate_normal(np.zeros(3), v)
        k = pp @ c.T @ np.linalg.inv(c @ pp @ c.T + v)
        xh = xp + k @ (z - c @ xp)
        p = (np.eye(6) - k @ c) @ pp
        p = 0.5 * (p + p.T)
        viol += abs(x[3]) > 1.0
    return viol / steps, res


_KF_CASES = [
    pytest.param("robust-epc", "box", id="robust-epc-belief"),
    pytest.param("fixed-bound", "box", id="fixed-bound-at-delta0"),
    pytest.param("robust-epc", "marginal", id="robust-epc-belief-marginal"),
]


@pytest.mark.parametrize("mode,tightening", _KF_CASES)
def test_kalman_filtered_loop_violation_frequency(mode, tightening):
    """The realistic loop (estimate with noise, not the true state): the velocity limit of the
    true state is violated in at most alpha of the steps (binomial tolerance, 3000 steps;
    the bound pressed ~90 % of the time). The fixed-bound configuration with the steady-state
    stage-0 bound (0.0565) is the control case."""
    alpha, steps = 0.05, 3000
    fixed = np.array([0.01] * 3 + [0.0565] * 3) if mode == "fixed-bound" else None
    freq, res = _kf_loop(mode, steps, 0, fixed, tightening=tightening)
    msg = (f"{mode}/{tightening}: true-state |v_n| > 1 in {freq:.4f} of {steps} steps "
           f"(alpha {alpha}); "
           f"delta_x v_n at stages 0, 1, N: {res.delta_x[0, 3]:.4f}, {res.delta_x[1, 3]:.4f}, "
           f"{res.delta_x[-1, 3]:.4f}")
    print(msg)
    assert freq <= _binomial_bound(alpha, steps), msg
