"""The condensed QP of eqs. 11-12 against an independent construction by simulation."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.control.condensed import CondensedProblem, soft_qp

from ._ctl import independent_condensed

HYP = dict(derandomize=True, deadline=None)


def _close(x, y, what):
    scale = max(1.0, float(np.abs(y).max(initial=0.0)))
    err = float(np.abs(x - y).max(initial=0.0))
    assert err <= 1e-9 * scale, f"{what}: {err:.3e} (scale {scale:.3g})"


@settings(max_examples=80, **HYP)
@given(seed=st.integers(0, 2**32 - 1))
def test_condensed_matrices_and_vectors_equal_simulation(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 6)), int(rng.integers(1, 4))
    N = int(rng.integers(1, 13))
    rx, ru = int(rng.integers(0, 5)), int(rng.integers(0, 4))
    a = np.eye(n) + 0.3 * rng.normal(size=(n, n))
    b = rng.normal(size=(n, m))
    lq = rng.normal(size=(n, n))
    q = lq @ lq.T
    lt = rng.normal(size=(n, n))
    qt = lt @ lt.T
    lr = rng.normal(size=(m, m))
    r = lr @ lr.T + 0.1 * np.eye(m)
    gx, gu = rng.normal(size=(rx, n)), rng.normal(size=(ru, m))
    prob = CondensedProblem(a, b, q, r, qt, N, gx, gu)
    c_tilde, x_star, u_star, u_c = (rng.normal(size=n), rng.normal(size=n),
                                    rng.normal(size=m), rng.normal(size=m))
    ref = rng.normal(size=(N, n))
    gx_t, gu_t = rng.normal(size=(N, rx)), rng.normal(size=(N, ru))
    h, gamma = prob.vectors(c_tilde, ref - x_star, u_c, gx_t, gu_t, x_star, u_star)
    H2, h2, G2, g2 = independent_condensed(a, b, c_tilde, q, r, qt, N, gx, gx_t, gu, gu_t,
                                           x_star, u_star, ref, u_c)
    _close(prob.H, H2, "H")
    _close(h, h2, "h")
    assert prob.Gamma.shape == (N * (rx + ru), N * m) == G2.shape
    _close(prob.Gamma, G2, "Gamma")
    _close(gamma, g2, "gamma")
    # Row layout: state rows stage-major, then input rows.
    assert prob.rows == N * (rx + ru)
    for i in range(prob.rows):
        if i < N * rx:
            assert (prob.row_kind[i], prob.row_stage[i], prob.row_local[i]) == (0, i // rx,
                                                                                i % rx)
        else:
            j = i - N * rx
            assert (prob.row_kind[i], prob.row_stage[i], prob.row_local[i]) == (1, j // ru,
                                                                                j % ru)
    # Cached factors are consistent with H and Gamma.
    np.testing.assert_allclose(prob.Hinv @ prob.H, np.eye(N * m), atol=1e-8)
    np.testing.assert_allclose(prob.Gram, prob.Gamma @ np.linalg.solve(prob.H, prob.Gamma.T),
                               rtol=1e-8, atol=1e-10 * max(1.0, np.abs(prob.Gram).max(initial=0.0)))


def test_soft_qp_structure():
    """Slack QP over [u; s]: state rows get -I slack columns, inputs stay hard, s >= 0."""
    rng = np.random.default_rng(4)
    n, m, N = 2, 1, 4
    a = np.array([[1.0, 0.1], [0.0, 1.0]])
    b = np.array([[0.005], [0.1]])
    gx = np.array([[0.0, 1.0], [0.0, -1.0]])
    gu = np.array([[1.0], [-1.0]])
    prob = CondensedProblem(a, b, np.eye(n), np.eye(m), np.eye(n), N, gx, gu)
    hs, gs, h_extra = soft_qp(prob, 1e3, 1e2)
    ns = N * 2
    np.testing.assert_array_equal(hs[:N, :N], prob.H)
    np.testing.assert_array_equal(hs[N:, N:], 1e2 * np.eye(ns))
    np.testing.assert_array_equal(hs[:N, N:], 0.0)
    np.testing.assert_array_equal(gs[:ns, :N], prob.Gamma[:ns])
    np.testing.assert_array_equal(gs[:ns, N:], -np.eye(ns))
    np.testing.assert_array_equal(gs[ns:ns + N * 2, :N], prob.Gamma[ns:])
    np.testing.assert_array_equal(gs[ns:ns + N * 2, N:], 0.0)
    np.testing.assert_array_equal(gs[-ns:], np.hstack([np.zeros((ns, N)), -np.eye(ns)]))
    np.testing.assert_array_equal(h_extra, np.full(ns, 1e3))
    del rng
