"""Belief propagation, chance-constraint bounds and constraint tightening (DESIGN.md 2.3-2.5).

Everything here is per cycle and allocation-bounded: shapes are fixed by (n, m, N).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.special import gammaincinv, ndtri

from repc_companion.control import kernels

# The quantiles are scipy.stats' own arithmetic (chi2._ppf, norm._ppf), bit for bit, without
# importing scipy.stats: that import alone costs ~1.6 s of the daemon's start-up, which is
# also how soon a restarted daemon is back (tests/control/test_tube.py compares them).


def chi2_quantile(alpha: float, dof: int) -> float:
    """chi2.ppf(1 - alpha, dof): the ellipsoid level of eqs. 7-8."""
    return float(2 * gammaincinv(dof / 2, 1.0 - alpha))


def normal_quantile(alpha: float) -> float:
    """Phi^-1(1 - alpha): the per-row quantile of the `marginal` tightening."""
    return float(ndtri(1.0 - alpha))


def propagate_belief(a, b, gains, sigma0, w, c, v):
    """Covariance of the state under the ancillary loop (eq. 3 with A - B K_k).

    P_k = A_cl Sigma_k A_cl^T + W; L_k = C P_k C^T + V;
    Sigma_{k+1} = P_k - P_k C^T L_k^{-1} C P_k.

    Parameters
    ----------
    a : (n, n), b : (n, m), gains : (N, m, n) ancillary gains K_k
    sigma0 : (n, n) current estimator covariance
    w : (n, n) process noise per period; c : (p, n); v : (p, p) measurement noise

    Returns
    -------
    sigma : ndarray, shape (N + 1, n, n); sigma[0] = sigma0.
    """
    horizon = gains.shape[0]
    n = a.shape[0]
    out = np.empty((horizon + 1, n, n))
    out[0] = sigma0
    s = sigma0
    has_meas = c.shape[0] > 0
    for k in range(horizon):
        acl = a - b @ gains[k]
        p = acl @ s @ acl.T + w
        if has_meas:
            pct = p @ c.T
            ell = c @ pct + v
            s = p - pct @ np.linalg.solve(ell, pct.T)
            s = 0.5 * (s + s.T)
        else:
            s = p
        out[k + 1] = s
    return out


def box_bounds(sigma: np.ndarray, level: float) -> np.ndarray:
    """delta = sqrt(level * diag(Sigma)) (eq. 7). ``sigma`` (..., n, n) -> (..., n)."""
    return diag_bounds(np.diagonal(sigma, axis1=-2, axis2=-1), level)


def diag_bounds(var: np.ndarray, level: float) -> np.ndarray:
    """delta = sqrt(level * var) for variances ``var`` (any shape), negatives clipped."""
    return np.sqrt(level * np.maximum(var, 0.0))


def input_covariances(gains: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """K_k Sigma_k K_k^T for k = 0..N-1: (N, m, n), (N+1, n, n) -> (N, m, m)."""
    ks = gains @ sigma[: gains.shape[0]]
    return ks @ np.transpose(gains, (0, 2, 1))


def input_variances(gains: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """diag(K_k Sigma_k K_k^T) for k = 0..N-1, shape (N, m) (what eq. 8 needs)."""
    return ((gains @ sigma[: gains.shape[0]]) * gains).sum(axis=2)


def tighten_box(G: np.ndarray, g: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """g~_j = g_j - sum_i |G_ji| delta_i (eq. 9 with |G|: right for lower-bound rows too).

    ``G`` (r, d), ``g`` (r,), ``delta`` (K, d) per stage -> (K, r).
    """
    return g[None, :] - delta @ np.abs(G).T


def tighten_marginal(G: np.ndarray, g: np.ndarray, cov: np.ndarray, quantile: float):
    """g~_j = g_j - Phi^-1(1-alpha) sqrt(G_j Sigma G_j^T) per row and stage.

    ``cov`` (K, d, d) -> (K, r). A per-constraint guarantee, less conservative than the box.
    """
    var = ((G[None] @ cov) * G[None]).sum(axis=2)
    return g[None, :] - quantile * np.sqrt(np.maximum(var, 0.0))


def _not_psd(sigma):
    ev_min = float(np.linalg.eigvalsh(0.5 * (sigma + sigma.T))[0])
    return f"covariance is not positive semidefinite (min eigenvalue {ev_min:.3g})"


_COV_MESSAGES = {  # covariance_check codes -> message (only on failure)
    1: lambda s: "covariance has NaN/Inf entries",
    2: lambda s: "covariance is not symmetric",
    3: lambda s: f"covariance has a negative variance ({float(s.diagonal().min()):.3g})",
    4: _not_psd,
}


def covariance_problem(sigma: np.ndarray, sym_tol: float = 1e-9, psd_tol: float = 1e-12,
                       impl: str = "c"):
    """Why ``sigma`` (n, n) is not a usable covariance, or None if it is.

    ``impl="c"`` uses the compiled check when it is built (float64, C-contiguous input; the
    caller resolves ``REPC_CONTROL_KERNELS``), else numpy.

    Checks in order: square, finite, symmetric (to ``sym_tol`` relative to max(1, max|sigma|);
    an exactly symmetric matrix skips the difference), no negative variance, semidefinite
    (a Cholesky factorization of sigma + jitter I, LAPACK potrf called directly: the control
    loop calls this twice per cycle).
    """
    if sigma.ndim != 2 or sigma.shape[0] != sigma.shape[1]:
        return f"covariance has shape {sigma.shape}, expected square"
    n = sigma.shape[0]
    if n == 0:
        return _covariance_problem_reference(sigma, sym_tol, psd_tol)
    if impl != "numpy" and kernels.compiled is not None and sigma.dtype == np.float64 \
            and sigma.flags.c_contiguous:
        code = kernels.compiled.covariance_check(sigma, n, sym_tol, psd_tol)
        if code == 0:
            return None
        if code in _COV_MESSAGES:
            return _COV_MESSAGES[code](sigma)
    if not math.isfinite(sigma.sum()):
        return "covariance has NaN/Inf entries"
    scale = max(1.0, float(sigma.max()), -float(sigma.min()))
    if not (sigma == sigma.T).all() and np.abs(sigma - sigma.T).max() > sym_tol * scale:
        return "covariance is not symmetric"
    d = sigma.diagonal()
    d_min = float(d.min())
    if d_min < 0:
        return f"covariance has a negative variance ({d_min:.3g})"
    jitter = psd_tol * scale + 1e-15 + 1e-12 * float(d.max())
    a = sigma.astype(float, copy=True)
    a.flat[:: n + 1] += jitter
    # a.T is Fortran-ordered (no copy); its upper triangle is a's lower one, what
    # np.linalg.cholesky factors.
    factor, info = _potrf(a.T, lower=0, clean=0, overwrite_a=1)
    if info == 0 and not math.isfinite(factor.sum()):
        # overflow in the factor: let numpy decide exactly as before (rare: entries > 1e150)
        return _covariance_problem_reference(sigma, sym_tol, psd_tol)
    if info != 0:
        return _not_psd(sigma)
    return None


def _covariance_problem_reference(sigma: np.ndarray, sym_tol: float = 1e-9,
                                  psd_tol: float = 1e-12):
    """The plain numpy statement of ``covariance_problem`` (its reference in the tests)."""
    if sigma.ndim != 2 or sigma.shape[0] != sigma.shape[1]:
        return f"covariance has shape {sigma.shape}, expected square"
    if not np.isfinite(sigma.sum()):
        return "covariance has NaN/Inf entries"
    scale = max(1.0, float(np.abs(sigma).max()))
    if np.abs(sigma - sigma.T).max() > sym_tol * scale:
        return "covariance is not symmetric"
    d = np.diagonal(sigma)
    if d.min() < 0:
        return f"covariance has a negative variance ({d.min():.3g})"
    jitter = psd_tol * scale + 1e-15 + 1e-12 * float(d.max())
    try:
        np.linalg.cholesky(sigma + jitter * np.eye(sigma.shape[0]))
    except np.linalg.LinAlgError:
        ev_min = float(np.linalg.eigvalsh(0.5 * (sigma + sigma.T))[0])
        return f"covariance is not positive semidefinite (min eigenvalue {ev_min:.3g})"
    return None


def _row_selection(c, n: int):
    """The int64 indices sel with C = I[sel] (each row of C one 1.0, the rest 0), else None."""
    c = np.asarray(c, dtype=float)
    if c.ndim != 2 or c.shape[1] != n:
        return None
    sel = np.argmax(c, axis=1) if c.shape[0] else np.zeros(0, dtype=np.int64)
    if c.shape[0] and not np.array_equal(c, np.eye(n)[sel]):
        return None
    return np.ascontiguousarray(sel, dtype=np.int64)


class BeliefPropagator:
    """Fast belief propagation for one model version: the same recursion as
    ``propagate_belief`` written as a linear fractional map.

    With Sigma_k = X_k Y_k^-1 and S = C^T V^-1 C, one step of eq. 3 under the ancillary loop
    (A_k = A - B K_k) is linear in (X, Y):

        X_{k+1} = A_k X_k + W A_k^-T Y_k
        Y_{k+1} = A_k^-T Y_k + S X_{k+1}

    so Sigma_1..Sigma_N = X_k Y_k^-1 with [X_k; Y_k] = Pi_k [Sigma_0; I]. The products Pi_k are
    cached per measurement noise V; a cycle costs one batched product and one batched solve.
    Falls back to the direct recursion when A_k is (nearly) singular, when prod ||A_k^-1||
    exceeds ``growth_max`` (precision: about eps times that, relative), when the products
    grow past ``pi_max`` (precision: within 40 eps max|Pi|, relative), or the result is not a
    valid covariance.

    ``box`` gives only the box bounds (eqs. 7-8) of the same Sigma_k; with the compiled kernel
    (``impl``) and C a row selection it runs the direct recursion in C instead (no cached
    products: its cost does not depend on V changing, and it needs none of the conditions
    above). ``propagate`` gives the full Sigma_k (numpy).

    Parameters
    ----------
    a : (n, n), b : (n, m), gains : (N, m, n), w : (n, n), c : (p, n)
    impl : "auto" | "c" | "numpy" for ``box`` (``repc_companion.control.kernels``)
    """

    def __init__(self, a, b, gains, w, c, cond_max: float = 1e8, growth_max: float = 1e5,
                 pi_max: float = 1e6, impl: str = "auto"):
        self.pi_max = pi_max
        gains = np.ascontiguousarray(gains, dtype=float)
        w = np.ascontiguousarray(w, dtype=float)      # the compiled recursion reads it too
        self.a, self.b, self.gains, self.w, self.c = a, b, gains, w, c
        # Box bounds: "c" (compiled kernel, one call) or "numpy" (kernels.resolve).
        self.impl = kernels.resolve(impl)
        self._last = None  # (sigma0, v) of the last box() call, for last_sigma()
        N, n = gains.shape[0], a.shape[0]
        self.N, self.n = N, n
        acl = a[None] - np.einsum("ij,kjl->kil", b, gains)
        # The compiled direct recursion: A_k, W, and C as the indices of the states it
        # measures (None when C is not a row selection; then the products below are used).
        self.acl = np.ascontiguousarray(acl, dtype=float)
        self.sel = _row_selection(c, n)
        self.ok = bool(np.all(np.linalg.cond(acl) < cond_max))
        if self.ok:
            ainv = np.linalg.inv(acl)
            # X Y^-1 loses about log10(prod_k ||A_k^-1||) digits (a strongly contracting loop
            # makes A_k^-T, hence Y, grow while X does not); beyond growth_max the direct
            # recursion is used. Growth through the measurement term S does not cost precision.
            growth = float(np.prod(np.linalg.norm(ainv, ord=2, axis=(1, 2))))
            self.ok = growth <= growth_max
        if self.ok:
            ainv_t = np.transpose(ainv, (0, 2, 1))
            self._top = np.concatenate([acl, np.einsum("ij,kjl->kil", w, ainv_t)], axis=2)
            self._ainv_t = ainv_t
        self._v_key = None
        self._v_obj = None
        self._pi = None

    def _products(self, v):
        n, N = self.n, self.N
        if self.c.shape[0]:
            try:
                s = self.c.T @ np.linalg.solve(v, self.c)
            except np.linalg.LinAlgError:
                return None  # a singular V (exact measurements): the direct recursion copes
            if not np.isfinite(s).all():
                return None
        else:
            s = np.zeros((n, n))
        bottom = np.einsum("ij,kjl->kil", s, self._top)
        bottom[:, :, n:] += self._ainv_t
        m = np.concatenate([self._top, bottom], axis=1)     # (N, 2n, 2n)
        pi = np.empty((N, 2 * n, 2 * n))
        acc = np.eye(2 * n)
        for k in range(N):
            acc = m[k] @ acc
            pi[k] = acc
        # Growth through the measurement term costs digits too (less than through A_k^-T): the
        # fast path is kept while max|Pi| <= pi_max (checked per V). Measured on 3000 random
        # systems against a long-double recursion: relative error <= 40 eps max|Pi|, i.e.
        # <= 1e-8 at pi_max = 1e6 (1e9 allowed 3.7e-6). The quadrotor at 100 Hz reaches
        # 6e5 with V = 1e-4 at full precision (7e-16).
        if not np.abs(pi).max() <= self.pi_max:
            return None
        return pi

    def _update_v(self, v) -> bool:
        """Refresh the cached products for noise ``v``; True when the fast path applies."""
        if not self.ok:
            return False
        if v is self._v_obj and not v.flags.writeable:
            return self._pi is not None      # the very same read-only V as last time
        self._v_obj = v
        key = v.tobytes()
        if key != self._v_key:
            self._pi = self._products(v)
            self._v_key = key
        return self._pi is not None

    @property
    def compiled(self) -> bool:
        """The compiled direct recursion applies (the kernel is used and C is a selection)."""
        return self.impl == "c" and self.sel is not None

    def _fast(self, sigma0):
        """Sigma_0..Sigma_N (N + 1, n, n) by X_k Y_k^-1, or None when the direct recursion
        must run (singular Y_k, a non-finite entry or a diagonal < -1e-12)."""
        n = self.n
        z0 = np.concatenate([sigma0, np.eye(n)], axis=0)      # (2n, n)
        z = self._pi @ z0                                      # (N, 2n, n)
        x, y = z[:, :n], z[:, n:]
        # Sigma_k = X_k Y_k^-1  <=>  Sigma_k^T = Y_k^-T X_k^T (Sigma symmetric)
        try:
            sig = np.linalg.solve(np.transpose(y, (0, 2, 1)), np.transpose(x, (0, 2, 1)))
        except np.linalg.LinAlgError:
            return None
        out = np.empty((self.N + 1, n, n))
        out[0] = sigma0
        np.add(sig, np.transpose(sig, (0, 2, 1)), out=out[1:])
        out[1:] *= 0.5
        if not np.isfinite(out.sum()) or np.diagonal(out, axis1=1, axis2=2).min() < -1e-12:
            return None
        return out

    def propagate(self, sigma0, v):
        """Sigma_0..Sigma_N, shape (N + 1, n, n), for covariance ``sigma0`` and noise ``v``."""
        out = self._fast(sigma0) if self._update_v(v) else None
        if out is None:
            return propagate_belief(self.a, self.b, self.gains, sigma0, self.w, self.c, v)
        return out

    def box(self, sigma0, v, level: float):
        """The box bounds of Sigma_0..Sigma_N (eqs. 3, 7, 8) without forming Sigma in Python.

        Returns (dx (N + 1, n), du (N, m), fast): dx = sqrt(level * diag Sigma_k),
        du = sqrt(level * diag(K_k Sigma_k K_k^T)); ``fast`` is False when numpy's direct
        recursion ran (the fallback: the compiled recursion refused, e.g. P[sel, sel] + V not
        positive definite, or the conditions of ``propagate``). The full Sigma_k of this call
        are available lazily from ``last_sigma()``.
        """
        self._last = (sigma0, v)  # as passed (not copied: the cycle's own arrays)
        if self.compiled:
            dx = np.empty((self.N + 1, self.n))
            du = np.empty((self.N, self.gains.shape[1]))
            try:
                ok = kernels.compiled.box_bounds(
                    self.acl, self.w, self.sel, np.ascontiguousarray(v, dtype=float),
                    np.ascontiguousarray(sigma0, dtype=float), self.gains, dx, du,
                    float(level), self.N, self.n, self.gains.shape[1], self.sel.shape[0])
            except ValueError:    # an array of the wrong size: numpy's recursion says which
                ok = False
            if ok:
                return dx, du, True
        if self._update_v(v):
            sigma = self._fast(sigma0)
            if sigma is not None:
                return box_bounds(sigma, level), diag_bounds(
                    input_variances(self.gains, sigma), level), True
        try:
            sigma = propagate_belief(self.a, self.b, self.gains, sigma0, self.w, self.c, v)
        except np.linalg.LinAlgError:
            # C P C^T + V numerically singular (zero P and V, or a covariance beyond
            # float64's range against V): no finite bound past stage 0 (RobustEPC then flies
            # its fallback covariance's tube).
            dx = np.full((self.N + 1, self.n), np.inf)
            dx[0] = box_bounds(sigma0, level)
            return dx, np.full((self.N, self.gains.shape[1]), np.inf), False
        return box_bounds(sigma, level), diag_bounds(input_variances(self.gains, sigma),
                                                     level), False

    def last_sigma(self):
        """Sigma_0..Sigma_N (N + 1, n, n) of the last ``box`` call (computed now), or None."""
        return None if self._last is None else self.propagate(*self._last)
