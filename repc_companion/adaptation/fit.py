"""Fitting ISSGPR hyperparameters to recorded data (the paper optimized them offline).

Gijsberts and Metta's sparse spectrum features approximate the squared-exponential kernel
``k(a, b) = sigma_f^2 exp(-1/2 sum_i (a_i - b_i)^2 / l_i^2)`` with observation noise
``sigma_n`` (``ISSGPRSettings``: ``length_scales``, ``signal_std``, ``noise_std``). The
hyperparameters are fitted here by maximizing the log marginal likelihood of an exact GP with
that kernel on a seeded random subsample of the training pairs (the standard recipe; the
outputs are independent GPs sharing one kernel, as the element-wise learner shares its
features), with L-BFGS-B on the log hyperparameters and the analytic gradient.

The training pairs are formed by the daemon's own code path: :func:`training_pairs` runs
``Adaptation.observe`` (the adaptation ``make_adaptation`` builds for the flight's settings)
over the recorded cycles with a learner that only records what it is given, so the inputs
zeta = (x_{k-1}, u_{k-1}) and targets rho_k (nominal model, learned rows, outlier rejection)
are exactly those the flight's learner would have been fed.

:func:`ssgp_log_marginal_likelihood` scores the learner itself (its seeded random features,
``n_frequencies`` of them) on all pairs: the evidence of the Bayesian linear regression the
recursive ridge regression of ``ISSGPR`` computes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from repc_companion.adaptation.issgpr import ISSGPR
from repc_companion.adaptation.settings import AdaptationSettings, ISSGPRSettings
from repc_companion.adaptation.status import SampleStatus

LOG_2PI = math.log(2.0 * math.pi)
#: Bounds of the fitted values (input / output units): a length scale at the upper bound
#: means the input hardly matters; the noise floor keeps the Gram matrix well conditioned.
LENGTH_SCALE_BOUNDS = (1e-2, 1e3)
SIGNAL_STD_BOUNDS = (1e-5, 10.0)
NOISE_STD_BOUNDS = (1e-5, 10.0)


class _Recorder:
    """A ``Learner`` that keeps every sample it is given and predicts zero."""

    impl = "numpy"

    def __init__(self, n_outputs: int) -> None:
        self.zetas: list[np.ndarray] = []
        self.rhos: list[np.ndarray] = []
        self._zero = np.zeros(n_outputs)

    def update(self, zeta: np.ndarray, rho: np.ndarray) -> SampleStatus:
        self.zetas.append(np.array(zeta, dtype=float))
        self.rhos.append(np.array(rho, dtype=float))
        return SampleStatus.ACCEPTED

    def predict(self, zeta: np.ndarray) -> np.ndarray:
        return self._zero

    def reset(self, clear: bool) -> None:
        pass


def training_pairs(adaptation_settings: AdaptationSettings, model, dt_s: float,
                   transitions: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]],
                   ) -> tuple[np.ndarray, np.ndarray, dict]:
    """The learner's training pairs for recorded transitions ``(x_k, u_prev, x_prev)``.

    Each transition goes through ``Adaptation.observe`` of the adaptation ``make_adaptation``
    builds for ``adaptation_settings`` (its ``kind`` is immaterial: the learner is replaced by
    a recorder), as the daemon's ``ControlCycle`` calls it. Returns ``Z`` (K, n + m), ``Y``
    (K, p) of the accepted samples and the count of each sample status (str -> int).
    """
    from repc_companion.adaptation.factory import make_adaptation

    settings = dataclasses.replace(adaptation_settings, kind="none")
    adapt = make_adaptation(settings, model, dt_s)
    rec = _Recorder(len(settings.learned_outputs))
    adapt.learner = rec
    for x_k, u_prev, x_prev in transitions:
        adapt.observe(x_k, u_prev, x_prev)
    counts = {str(k): v for k, v in adapt.counts.items()}
    d = adapt.n + adapt.m
    z = np.array(rec.zetas, dtype=float).reshape(-1, d)
    y = np.array(rec.rhos, dtype=float).reshape(-1, len(settings.learned_outputs))
    return z, y, counts


# ----------------------------------------------------------------------------- exact GP


def _check_data(z: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = np.asarray(z, dtype=float)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if z.ndim != 2 or y.ndim != 2 or z.shape[0] != y.shape[0]:
        raise ValueError(f"need Z (K, d) and Y (K, p) with the same K, got {z.shape}, {y.shape}")
    if z.shape[0] < 2:
        raise ValueError(f"need at least 2 samples, got {z.shape[0]}")
    if not (np.isfinite(z).all() and np.isfinite(y).all()):
        raise ValueError("Z and Y must be finite")
    return z, y


def _nlml_and_grad(theta: np.ndarray, z: np.ndarray, y: np.ndarray):
    """Negative log marginal likelihood of independent GPs (one per column of y) sharing the
    ARD squared-exponential kernel, and its gradient in ``theta = log [l_1..l_d, sf, sn]``."""
    n, d = z.shape
    p = y.shape[1]
    ell = np.exp(theta[:d])
    sf2 = math.exp(2.0 * theta[d])
    sn2 = math.exp(2.0 * theta[d + 1])
    zs = z / ell
    sq = np.sum(zs * zs, axis=1)
    r2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * (zs @ zs.T), 0.0)
    kf = sf2 * np.exp(-0.5 * r2)
    k = kf + sn2 * np.eye(n)
    try:
        c = np.linalg.cholesky(k)
    except np.linalg.LinAlgError:
        return np.inf, np.zeros_like(theta)
    from scipy.linalg import cho_solve

    alpha = cho_solve((c, True), y)                             # K^-1 Y (n, p)
    logdet = 2.0 * np.sum(np.log(np.diag(c)))
    nlml = 0.5 * float(np.sum(y * alpha)) + 0.5 * p * logdet + 0.5 * n * p * LOG_2PI
    from scipy.linalg.lapack import dpotri

    kinv, info = dpotri(c, lower=1)                             # K^-1 (lower triangle)
    if info != 0:
        return np.inf, np.zeros_like(theta)
    kinv = np.tril(kinv) + np.tril(kinv, -1).T
    w = alpha @ alpha.T - p * kinv                              # d nlml = -1/2 tr(W dK)
    wk = w * kf
    grad = np.empty_like(theta)
    for i in range(d):                                          # dK/dlog l_i = Kf * D_i / l_i^2
        col = zs[:, i]
        di = (col[:, None] - col[None, :]) ** 2
        grad[i] = -0.5 * float(np.sum(wk * di))
    grad[d] = -0.5 * float(np.sum(wk)) * 2.0                    # dK/dlog sf = 2 Kf
    grad[d + 1] = -0.5 * float(np.trace(w)) * 2.0 * sn2          # dK/dlog sn = 2 sn^2 I
    return nlml, grad


def gp_log_marginal_likelihood(z: np.ndarray, y: np.ndarray, length_scales, signal_std: float,
                               noise_std: float) -> float:
    """Exact-GP log marginal likelihood of ``Y`` (K, p) at ``Z`` (K, d), summed over outputs.

    ``inf`` length scales (an ignored input) are allowed.
    """
    z, y = _check_data(z, y)
    ell = np.asarray(length_scales, dtype=float)
    if ell.shape != (z.shape[1],):
        raise ValueError(f"{ell.size} length scales for {z.shape[1]} inputs")
    keep = np.isfinite(ell)
    theta = np.log(np.r_[ell[keep], signal_std, noise_std])
    return -_nlml_and_grad(theta, z[:, keep], y)[0]


@dataclass(frozen=True)
class FitResult:
    """Fitted kernel hyperparameters and the evidence before and after (exact GP, subsample).

    ``log_ml`` / ``log_ml_start`` are the log marginal likelihoods (nats, summed over the
    outputs) on the subsample of ``n_points`` pairs at the fit and at the starting values.
    """

    length_scales: tuple[float, ...]
    signal_std: float
    noise_std: float
    log_ml: float
    log_ml_start: float
    n_points: int
    iterations: int
    converged: bool
    message: str

    def settings(self, base: ISSGPRSettings | None = None) -> ISSGPRSettings:
        """``base`` (default ``ISSGPRSettings()``) with the fitted values."""
        return dataclasses.replace(base or ISSGPRSettings(), length_scales=self.length_scales,
                                   signal_std=self.signal_std, noise_std=self.noise_std)


def subsample(n_total: int, n_points: int, seed: int) -> np.ndarray:
    """Sorted indices of a seeded random subsample of ``min(n_points, n_total)`` samples."""
    if n_points >= n_total:
        return np.arange(n_total)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n_total, size=n_points, replace=False))


def fit_hyperparameters(z: np.ndarray, y: np.ndarray, start: ISSGPRSettings | None = None, *,
                        n_points: int = 1000, seed: int = 0, max_iter: int = 100) -> FitResult:
    """Maximize the exact-GP log marginal likelihood over length scales, signal and noise std.

    ``start`` (default ``ISSGPRSettings()``) gives the starting point; its ``inf`` length
    scales (inputs the learner ignores, e.g. the lag model's thrust acceleration) stay ``inf``
    and are not fitted. Fitted on a seeded subsample of ``n_points`` pairs with L-BFGS-B.
    Deterministic for a seed.
    """
    from scipy.optimize import minimize

    z, y = _check_data(z, y)
    start = start or ISSGPRSettings()
    d = z.shape[1]
    if len(start.length_scales) != d:
        raise ValueError(f"start has {len(start.length_scales)} length scales, the data has "
                         f"{d} inputs")
    ell0 = np.asarray(start.length_scales, dtype=float)
    keep = np.isfinite(ell0)
    idx = subsample(z.shape[0], n_points, seed)
    zs, ys = z[idx][:, keep], y[idx]
    d_fit = int(keep.sum())
    bounds = ([tuple(map(math.log, LENGTH_SCALE_BOUNDS))] * d_fit
              + [tuple(map(math.log, SIGNAL_STD_BOUNDS)), tuple(map(math.log, NOISE_STD_BOUNDS))])
    lo = np.array([bd[0] for bd in bounds])
    hi = np.array([bd[1] for bd in bounds])
    theta0 = np.clip(np.log(np.r_[ell0[keep], start.signal_std, start.noise_std]), lo, hi)
    nlml0 = _nlml_and_grad(theta0, zs, ys)[0]
    res = minimize(_nlml_and_grad, theta0, args=(zs, ys), jac=True, method="L-BFGS-B",
                   bounds=bounds, options={"maxiter": max_iter})
    ell = np.full(d, np.inf)
    ell[keep] = np.exp(res.x[:d_fit])
    return FitResult(
        length_scales=tuple(float(v) for v in ell), signal_std=float(np.exp(res.x[d_fit])),
        noise_std=float(np.exp(res.x[d_fit + 1])), log_ml=-float(res.fun),
        log_ml_start=-float(nlml0), n_points=len(idx), iterations=int(res.nit),
        converged=bool(res.success), message=str(res.message))


# ---------------------------------------------------------------------- the learner itself


def ssgp_log_marginal_likelihood(settings: ISSGPRSettings, z: np.ndarray, y: np.ndarray) -> float:
    """Log evidence of ``Y`` (K, p) under the ISSGPR learner ``settings`` builds (its seeded
    features phi, weights w ~ N(0, I), noise sigma_n): the Bayesian linear regression whose
    posterior mean the learner's recursive ridge regression computes. Summed over outputs."""
    z, y = _check_data(z, y)
    learner = ISSGPR(settings, z.shape[1], y.shape[1], impl="numpy")
    phi = np.array([learner.features(row) for row in z])        # (K, s)
    n, s = phi.shape
    p = y.shape[1]
    sn2 = settings.noise_std ** 2
    a = phi.T @ phi + sn2 * np.eye(s)
    c = np.linalg.cholesky(a)
    b = phi.T @ y                                               # (s, p)
    v = np.linalg.solve(c, b)
    quad = (float(np.sum(y * y)) - float(np.sum(v * v))) / sn2
    logdet = 2.0 * np.sum(np.log(np.diag(c))) + (n - s) * math.log(sn2)
    return -0.5 * quad - 0.5 * p * logdet - 0.5 * n * p * LOG_2PI
