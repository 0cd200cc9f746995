"""Acceptance point 2: tightening, LQR gains, error-dynamics stability, belief propagation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2, norm

from repc_companion.control import kernels
from repc_companion.control.lqr import dare_gain, finite_horizon_lqr
from repc_companion.control.tube import (
    BeliefPropagator,
    box_bounds,
    chi2_quantile,
    input_variances,
    normal_quantile,
    propagate_belief,
    tighten_box,
    tighten_marginal,
)

from ._ctl import (
    belief_recursion,
    belief_recursion_ld,
    double_integrator_ab,
    quad_settings,
    riccati_gains,
)

HYP = dict(derandomize=True, deadline=None)


def _rows(rng, d, r, box):
    """r constraint rows in R^d: signed unit rows (box, upper and lower) or general rows."""
    if box:
        G = np.zeros((r, d))
        G[np.arange(r), rng.integers(0, d, size=r)] = rng.choice([-1.0, 1.0], size=r) * \
            rng.uniform(0.2, 3.0, size=r)
        return G
    return rng.normal(size=(r, d))


# ---------------------------------------------------------------- tightening
@settings(max_examples=60, **HYP)
@given(seed=st.integers(0, 2**32 - 1), box=st.booleans())
def test_tighten_box_keeps_the_delta_box_inside_the_nominal_set(seed, box):
    """Tightened set + Box(delta) (Minkowski sum) lies inside the nominal set, for upper and
    lower box rows and for general rows; and the bound is tight (the worst corner touches)."""
    rng = np.random.default_rng(seed)
    d, r, stages = int(rng.integers(1, 5)), int(rng.integers(1, 7)), 3
    G = _rows(rng, d, r, box)
    g = rng.uniform(0.5, 3.0, size=r)
    delta = rng.uniform(0.0, 0.3, size=(stages, d))
    gt = tighten_box(G, g, delta)
    assert gt.shape == (stages, r)
    assert np.all(gt <= g[None] + 1e-15)
    for k in range(stages):
        # Random points of the tightened set, random perturbations of the box: stay nominal.
        z = rng.uniform(-3, 3, size=(4000, d))
        z = z[np.all(z @ G.T <= gt[k], axis=1)]
        e = rng.uniform(-1, 1, size=(z.shape[0], d)) * delta[k]
        assert np.all((z + e) @ G.T <= g + 1e-12)
        # Tightness: the support of Box(delta) in direction g_j is sum_i |G_ji| delta_i.
        corners = np.sign(G) * delta[k]           # (r, d): worst corner per row
        np.testing.assert_allclose(gt[k] + np.sum(G * corners, axis=1), g, atol=1e-12)


def test_tighten_box_lower_rows_move_inward():
    """The paper's g - G delta would loosen a lower bound: -x <= 1 must become -x <= 0.7."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -2.0]])
    g = np.array([1.0, 1.0, 4.0])
    gt = tighten_box(G, g, np.array([[0.3, 0.5]]))
    np.testing.assert_allclose(gt[0], [0.7, 0.7, 3.0])


@settings(max_examples=60, **HYP)
@given(seed=st.integers(0, 2**32 - 1), box=st.booleans())
def test_tighten_marginal_is_the_exact_per_row_quantile(seed, box):
    """g~_j = g_j - Phi^-1(1 - alpha) sqrt(g_j' Sigma g_j): on the tightened boundary the
    Gaussian mass beyond the nominal row is exactly alpha; tightened inside nominal."""
    rng = np.random.default_rng(seed)
    d, r, stages = int(rng.integers(1, 5)), int(rng.integers(1, 7)), 2
    G = _rows(rng, d, r, box)
    g = rng.uniform(0.5, 3.0, size=r)
    L = rng.normal(size=(stages, d, d)) * 0.2
    cov = L @ np.transpose(L, (0, 2, 1))
    alpha = float(rng.uniform(0.001, 0.2))
    gt = tighten_marginal(G, g, cov, normal_quantile(alpha))
    assert np.all(gt <= g[None] + 1e-15)
    for k in range(stages):
        sd = np.sqrt(np.einsum("ji,il,jl->j", G, cov[k], G))
        p = norm.sf((g - gt[k]) / np.where(sd > 0, sd, 1.0))
        np.testing.assert_allclose(p[sd > 1e-12], alpha, rtol=1e-9)


def test_box_bounds_equations_7_8():
    """delta^x = sqrt(chi2_n(alpha) diag(Sigma)), delta^u = sqrt(chi2_n diag(K Sigma K'))."""
    rng = np.random.default_rng(3)
    n, m, N = 4, 2, 5
    L = rng.normal(size=(N + 1, n, n))
    sig = L @ np.transpose(L, (0, 2, 1))
    K = rng.normal(size=(N, m, n))
    level = chi2_quantile(0.01, n)
    assert level == pytest.approx(chi2.ppf(0.99, n), rel=1e-12)
    np.testing.assert_allclose(box_bounds(sig, level),
                               np.sqrt(level * np.diagonal(sig, axis1=1, axis2=2)), rtol=1e-13)
    ku = np.array([np.diag(K[k] @ sig[k] @ K[k].T) for k in range(N)])
    np.testing.assert_allclose(input_variances(K, sig), ku, rtol=1e-12)


# ---------------------------------------------------------------- LQR
@settings(max_examples=40, **HYP)
@given(seed=st.integers(0, 2**32 - 1), terminal=st.booleans())
def test_finite_horizon_lqr_equals_dynamic_programme(seed, terminal):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 6)), int(rng.integers(1, 4))
    a = rng.normal(size=(n, n))
    b = rng.normal(size=(n, m))
    lq = rng.normal(size=(n, n))
    q = lq @ lq.T + 0.1 * np.eye(n)
    lr = rng.normal(size=(m, m))
    r = lr @ lr.T + 0.1 * np.eye(m)
    qt = None
    if terminal:
        lt = rng.normal(size=(n, n))
        qt = lt @ lt.T
    N = int(rng.integers(1, 15))
    got = finite_horizon_lqr(a, b, q, r, N, qt)
    ref = riccati_gains(a, b, q, r, N, qt)
    assert got.shape == (N, m, n)
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-10 * max(1.0, np.abs(ref).max()))


def test_lqr_long_horizon_first_gain_tends_to_dare():
    """K_0 of a long horizon equals the infinite-horizon DARE gain (scipy, solved here)."""
    s = quad_settings()
    a, b = double_integrator_ab(0.01, 3)
    p = scipy.linalg.solve_discrete_are(a, b, s.q, s.r)
    k_dare = np.linalg.solve(s.r + b.T @ p @ b, b.T @ p @ a)
    gains = finite_horizon_lqr(a, b, s.q, s.r, 3000)
    np.testing.assert_allclose(gains[0], k_dare, rtol=1e-8, atol=1e-10)
    k2, p2 = dare_gain(a, b, s.q, s.r)
    np.testing.assert_allclose(k2, k_dare, rtol=1e-10)
    np.testing.assert_allclose(p2, p, rtol=1e-10)
    # With the DARE terminal weight the recursion is stationary: every K_k is the DARE gain.
    stat = finite_horizon_lqr(a, b, s.q, s.r, 25, p)
    np.testing.assert_allclose(stat, np.broadcast_to(k_dare, stat.shape), rtol=1e-8,
                               atol=1e-10)
    # A short horizon is visibly different (the comparison above can fail).
    assert np.abs(finite_horizon_lqr(a, b, s.q, s.r, 25)[0] - k_dare).max() > 1e-3


@pytest.mark.parametrize("horizon", [25, 10])
def test_ancillary_error_dynamics_are_stable(horizon):
    """A - B K_k for the product's quadrotor settings (dt 0.01, q, r of ``quad_settings``):
    each has spectral radius < 1, and the error after the whole horizon contracts."""
    s = quad_settings()
    a, b = double_integrator_ab(s.dt_s, 3)
    gains = finite_horizon_lqr(a, b, s.q, s.r, horizon)
    prod = np.eye(6)
    radii = []
    for k in gains:
        acl = a - b @ k
        radii.append(max(abs(np.linalg.eigvals(acl))))
        prod = acl @ prod
    assert max(radii) < 1.0, radii
    rho_prod = max(abs(np.linalg.eigvals(prod)))
    assert rho_prod < 1.0, rho_prod
    # The applied (receding-horizon) ancillary loop A - B K_0 contracts geometrically.
    acl0 = a - b @ gains[0]
    assert np.linalg.norm(np.linalg.matrix_power(acl0, 400), 2) < 0.5
    if horizon == 25:
        assert np.linalg.norm(prod, 2) < 1.0
    # Sanity of the claim: the open loop does not contract.
    assert max(abs(np.linalg.eigvals(a))) >= 1.0


# ---------------------------------------------------------------- belief propagation
def _lr_statistic(samples, sigma):
    """Likelihood-ratio (Wishart) statistic of zero-mean samples against covariance sigma:
    N (tr(S^-1 ... )) ~ chi2 with n(n+1)/2 degrees of freedom under H0."""
    ns, n = samples.shape
    s = samples.T @ samples / ns
    m = np.linalg.solve(sigma, s)
    sign, logdet = np.linalg.slogdet(m)
    assert sign > 0
    return ns * (np.trace(m) - logdet - n), n * (n + 1) // 2


@pytest.mark.parametrize("case", ["position-measured", "no-measurement", "random-3d"])
def test_belief_propagation_matches_monte_carlo(case):
    """The stochastic system that eq. 3 with the ancillary loop describes exactly:

        e_{k+1} = (A - B K_k) e_k + w_k,  w ~ N(0, W)    (ancillary feedback on the true error)
        z_{k+1} = C e_{k+1} + v_{k+1},    v ~ N(0, V),   e_0 ~ N(0, Sigma_0)

    and a Kalman filter for it; Sigma_k of ``propagate_belief`` is the covariance of the
    filter error e_k - e^_k. 20000 samples per stage, Wishart likelihood-ratio test at
    1e-3/N per stage (Bonferroni). The open-loop recursion (A instead of A - BK) must be
    rejected by the same test (the test has power)."""
    rng = np.random.default_rng({"position-measured": 1, "no-measurement": 2,
                                 "random-3d": 3}[case])
    if case == "random-3d":
        n, m = 3, 1
        a = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
        b = rng.normal(size=(3, 1))
        c = rng.normal(size=(1, 3))
    else:
        n, m = 2, 1
        a, b = double_integrator_ab(0.1)
        c = np.array([[1.0, 0.0]]) if case == "position-measured" else np.zeros((0, 2))
    N = 8
    gains = finite_horizon_lqr(a, b, np.diag([5.0] * n), 0.05 * np.eye(m), N)
    lw = rng.normal(size=(n, n)) * 0.05
    w = lw @ lw.T + 1e-3 * np.eye(n)
    v = np.eye(c.shape[0]) * 0.02
    sigma0 = np.diag(rng.uniform(0.05, 0.2, size=n))
    sig = propagate_belief(a, b, gains, sigma0, w, c, v)
    np.testing.assert_allclose(sig, belief_recursion([a - b @ k for k in gains], sigma0, w, c,
                                                     v), rtol=1e-10, atol=1e-14)
    ns = 20000
    e = rng.multivariate_normal(np.zeros(n), sigma0, size=ns)
    e_hat = np.zeros((ns, n))
    thresh = chi2.ppf(1 - 1e-3 / N, n * (n + 1) // 2)
    s_filter = sigma0.copy()
    worst = 0.0
    sig_open = propagate_belief(a, b, np.zeros_like(gains), sigma0, w, c, v)
    for k in range(N):
        acl = a - b @ gains[k]
        e = e @ acl.T + rng.multivariate_normal(np.zeros(n), w, size=ns)
        e_hat = e_hat @ acl.T
        p = acl @ s_filter @ acl.T + w
        if c.shape[0]:
            z = e @ c.T + rng.multivariate_normal(np.zeros(c.shape[0]), v, size=ns)
            kf = p @ c.T @ np.linalg.inv(c @ p @ c.T + v)
            e_hat = e_hat + (z - e_hat @ c.T) @ kf.T
            s_filter = p - kf @ c @ p
        else:
            s_filter = p
        stat, _dof = _lr_statistic(e - e_hat, sig[k + 1])
        worst = max(worst, stat)
        assert stat < thresh, f"stage {k + 1}: LR {stat:.1f} >= {thresh:.1f}"
    # Power: the open-loop recursion (no ancillary feedback) is rejected at the last stage.
    wrong = _lr_statistic(e - e_hat, sig_open[N])[0]
    print(f"{case}: worst Wishart LR {worst:.1f} < {thresh:.1f}; open-loop recursion {wrong:.0f}")
    assert wrong > thresh, (worst, wrong, thresh)


def _random_system(rng, singular):
    n = int(rng.integers(2, 7))
    m = int(rng.integers(1, n + 1))
    p = int(rng.integers(0, n + 1))
    a = rng.normal(size=(n, n)) * rng.uniform(0.1, 1.5)
    if singular:
        u, sv, vt = np.linalg.svd(a)
        sv[-1] = 10 ** rng.uniform(-12, -9)
        a = u @ np.diag(sv) @ vt
    b = rng.normal(size=(n, m))
    N = int(rng.integers(1, 26))
    gains = finite_horizon_lqr(a, b, np.eye(n), np.eye(m), N)
    lw = rng.normal(size=(n, n))
    w = lw @ lw.T * 1e-3
    c = rng.normal(size=(p, n))
    lv = rng.normal(size=(p, p))
    v = lv @ lv.T + 1e-3 * np.eye(p)
    l0 = rng.normal(size=(n, n))
    s0 = l0 @ l0.T * rng.uniform(1e-4, 10)
    return a, b, gains, w, c, v, s0


def _rel_err(x, y):
    return float(np.max(np.abs(x - y)) / np.max(np.abs(y)))


def test_belief_propagator_equals_recursion_product_settings():
    """The fast propagator on the product's quadrotor settings (all measurement layouts)."""
    s = quad_settings()
    a, b = double_integrator_ab(s.dt_s, 3)
    rng = np.random.default_rng(11)
    for N in (10, 25):
        gains = finite_horizon_lqr(a, b, s.q, s.r, N)
        for c in (np.eye(6), np.hstack([np.eye(3), np.zeros((3, 3))]), np.zeros((0, 6))):
            bp = BeliefPropagator(a, b, gains, s.process_noise, c)
            for _ in range(5):
                l0 = rng.normal(size=(6, 6)) * 0.02
                v = np.diag(rng.uniform(1e-5, 1e-2, size=c.shape[0]))
                s0 = l0 @ l0.T
                got = bp.propagate(s0, v)
                ref = propagate_belief(a, b, gains, s0, s.process_noise, c, v)
                assert _rel_err(got, ref) <= 1e-10


@settings(max_examples=40, **HYP)
@given(seed=st.integers(0, 2**32 - 1))
def test_belief_propagator_fallback_nearly_singular_closed_loop(seed):
    """Nearly singular A - BK (A rank-deficient to 1e-9..1e-12): the fallback path."""
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _random_system(rng, singular=True)
    got = BeliefPropagator(a, b, gains, w, c).propagate(s0, v)
    assert _rel_err(got, propagate_belief(a, b, gains, s0, w, c, v)) <= 1e-10


@settings(max_examples=60, **HYP)
@given(seed=st.integers(0, 2**32 - 1))
def test_belief_propagator_equals_recursion_random_systems(seed):
    """Random (n <= 6, m, p, N <= 25) systems with well-conditioned but contracting A - BK."""
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _random_system(rng, singular=False)
    got = BeliefPropagator(a, b, gains, w, c).propagate(s0, v)
    err = _rel_err(got, propagate_belief(a, b, gains, s0, w, c, v))
    assert err <= 1e-10, f"relative error {err:.3e}"


def test_belief_propagator_minimal_reproduction():
    """BUGS.md #1 minimal case: constant, dense, contracting A - BK (spectral radius 0.26,
    condition number 12, far below the 1e8 fallback threshold), W = 1e-3 I, Sigma_0 = I, no
    measurement, N = 25. The last stage is off by ~5 % relative."""
    acl = np.array([[-0.207, 0.09, -0.255], [0.204, -0.107, 0.19], [0.083, 0.028, 0.025]])
    b = np.eye(3)
    gains = np.zeros((25, 3, 3))           # A - BK = acl
    w = 1e-3 * np.eye(3)
    c = np.zeros((0, 3))
    v = np.zeros((0, 0))
    s0 = np.eye(3)
    got = BeliefPropagator(acl, b, gains, w, c).propagate(s0, v)
    ref = propagate_belief(acl, b, gains, s0, w, c, v)
    np.testing.assert_allclose(ref[-1], belief_recursion([acl] * 25, s0, w, c, v)[-1],
                               rtol=1e-12)
    err_last = _rel_err(got[-1], ref[-1])
    assert _rel_err(got, ref) <= 1e-10, f"relative error {_rel_err(got, ref):.3e}, last " \
        f"stage {err_last:.3e}"


@pytest.mark.slow
@settings(max_examples=1500, **HYP)
@given(seed=st.integers(0, 2**32 - 1), singular=st.booleans())
def test_belief_propagator_equals_recursion_many(seed, singular):
    """The propagator is the recursion to its documented precision: against a long-double
    computation, its error is within 1e-10, within 20x the direct recursion's own, or, on
    the fast path, within 40 eps max|Pi| (the products' growth; 3000 random systems reached
    35). The float64 comparison alone failed at 2.8e-10 with max|Pi| = 1e5 (seed
    3763321472), and at pi_max = 1e9 the fast path was off by 3.7e-6."""
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _random_system(rng, singular=singular)
    bp = BeliefPropagator(a, b, gains, w, c)
    eps = np.finfo(float).eps
    for scale in (1.0, 1e-3):                     # the cached products are reused for a new V
        got = bp.propagate(s0, v * scale)
        growth = np.abs(bp._pi).max() if bp._update_v(v * scale) else 0.0
        ref = propagate_belief(a, b, gains, s0, w, c, v * scale)
        truth = belief_recursion_ld(a, b, gains, w, c, s0, v * scale).astype(float)
        err, err_ref = _rel_err(got, truth), _rel_err(ref, truth)
        assert err <= max(1e-10, 20 * err_ref, 40 * eps * growth), (err, err_ref, growth)


@pytest.mark.parametrize("impl", ["c", "numpy"])
def test_box_with_a_numerically_singular_innovation_gives_infinite_bounds(impl, monkeypatch):
    """C P C^T + V singular (exact measurements of a state nothing perturbs): the recursion
    cannot go on, and ``box`` says so with infinite bounds past stage 0 (empty tightened
    sets: the controller's status), never an exception in the control loop."""
    monkeypatch.delenv(kernels.ENV_VAR, raising=False)   # the test picks the implementation
    if impl == "c" and kernels.compiled is None:
        pytest.skip(kernels.UNAVAILABLE_REASON)
    n, N = 3, 5
    a, b = np.eye(n), np.zeros((n, 1))
    gains = np.zeros((N, 1, n))
    c, v = np.eye(n)[[0]], np.zeros((1, 1))
    s0 = np.diag([0.0, 1e-2, 1e-2])
    dx, du, fast = BeliefPropagator(a, b, gains, np.zeros((n, n)), c, impl=impl).box(
        s0, v, 9.0)
    assert not fast
    np.testing.assert_allclose(dx[0], np.sqrt(9.0 * np.diag(s0)))
    assert np.isinf(dx[1:]).all() and np.isinf(du).all()


@settings(max_examples=300, deadline=None)
@given(alpha=st.floats(1e-9, 0.5), dof=st.integers(1, 40))
def test_quantiles_are_scipy_stats_bit_for_bit(alpha, dof):
    """tube.py computes the quantiles without importing scipy.stats (its start-up cost); the
    numbers must be the very ones scipy.stats gives."""
    assert chi2_quantile(alpha, dof) == float(chi2.ppf(1.0 - alpha, dof))
    assert normal_quantile(alpha) == float(norm.ppf(1.0 - alpha))


def test_the_daemon_does_not_import_scipy_stats():
    import subprocess
    import sys
    code = ("import sys, repc_companion.service.app, repc_companion.service.run_command; "
            "print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
