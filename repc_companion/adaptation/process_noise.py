"""How much model error the tube must cover: the process noise W measured on a flight.

W (DESIGN.md 2.3, ``controller.process_noise_accel_m_s2``) is the covariance of what the
controller's corrected model (nominal f_d plus the learned rho^, eq. 2) fails to predict per
period. The belief recursion propagates it over the horizon, so what matters is the error k
periods ahead, not one: a disturbance that stays correlated over the horizon grows the error
linearly in k, white noise only as sqrt(k). Here both are measured on recorded transitions:

1. Replay the flight's adaptation (its learner and output low-pass) over the transitions as
   the daemon ran it (``correction`` at cycle k, then ``observe``), giving the corrected
   model's one-period residual ``r_{k+1} = x_{k+1} - f_d(x_k, u_k) - rho^_k`` (n,).
2. The k-step prediction error with the applied inputs is ``e_k = sum_j A^(k-1-j) r_j``
   (A = df_d/dx at hover), for every start inside a run of consecutive cycles.
3. The tube's open-loop covariance after k periods from zero is ``sum_j A^j W A^j^T``. W is
   proportional to ``process_noise_accel_m_s2**2``, so the level that makes the model's
   velocity std at stage N equal the measured one is ``level * measured / model`` per axis.

Pure: arrays in, arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VEL = slice(3, 6)   # the velocity rows of the quadrotor models (n = 6 and the lag model's 9)


def hover_a(model, dt_s: float) -> np.ndarray:
    """The discrete A (n, n) of ``model`` at x = 0 and its nominal (hover) input, as the tube
    propagates W."""
    from repc_companion.control.discretize import Discretizer

    x0 = np.zeros(model.n)
    return Discretizer(model, dt_s).linearize(x0, np.asarray(model.nominal_input(x0), float)).A


def corrected_residuals(adapt, transitions, predictor) -> list[np.ndarray]:
    """One-period residuals of the corrected model, split into runs of consecutive cycles.

    Parameters
    ----------
    adapt : Adaptation
        Built for the flight's settings (``make_adaptation``), fresh; it is stepped here.
    transitions : sequence of (x_k (n,), u_prev (m,), x_prev (n,))
        Consecutive controller cycles (``fit_command.transitions``); a transition whose
        ``x_prev`` is not the previous one's ``x_k`` starts a new run.
    predictor : callable (x (n,), u (m,)) -> (n,)
        The nominal discrete model f_d.

    Returns
    -------
    list of ndarray, each (K, n)
        Per run, ``x_k - f_d(x_prev, u_prev) - rho^`` with rho^ the correction the daemon
        used at x_prev (rows with a non-finite value are dropped with their run split).
    """
    runs: list[list[np.ndarray]] = []
    last_x = None
    corr = None
    u_before = None
    for x_k, u_prev, x_prev in transitions:
        if last_x is None or not np.array_equal(x_prev, last_x):
            runs.append([])      # a gap: the correction at x_prev, as near as the log allows
            corr = adapt.correction(x_prev, u_prev if u_before is None else u_before)
        r = np.asarray(x_k, float) - np.asarray(predictor(x_prev, u_prev), float) - corr.rho_hat
        if np.isfinite(r).all():
            runs[-1].append(r)
        else:
            runs.append([])
        corr = adapt.correction(x_k, u_prev)     # the daemon's next cycle: correction first,
        adapt.observe(x_k, u_prev, x_prev)       # then the learner update
        last_x, u_before = x_k, u_prev
    return [np.array(r) for r in runs if len(r)]


def k_step_errors(runs: list[np.ndarray], a: np.ndarray, k: int) -> np.ndarray:
    """``e_k = sum_{j<k} A^(k-1-j) r_{t+j}`` for every start t with k residuals after it in
    its run; shape (M, n) (M = 0 when no run is long enough)."""
    out = []
    for r in runs:
        m = len(r) - k + 1
        if m <= 0:
            continue
        e = np.zeros((m, r.shape[1]))
        for j in range(k):
            e = e @ a.T + r[j:j + m]
        out.append(e)
    return np.concatenate(out) if out else np.zeros((0, a.shape[0]))


def open_loop_std(a: np.ndarray, w: np.ndarray, k: int) -> np.ndarray:
    """sqrt(diag(sum_{j<k} A^j W A^j^T)): the model's k-step error std, (n,): the tube's own
    recursion (``control.tube.propagate_belief``) from zero, without feedback or
    measurements."""
    from repc_companion.control.tube import propagate_belief

    n = a.shape[0]
    sigma = propagate_belief(a, np.zeros((n, 1)), np.zeros((k, 1, n)), np.zeros((n, n)), w,
                             np.zeros((0, n)), np.zeros((0, 0)))[k]
    return np.sqrt(np.clip(np.diagonal(sigma), 0.0, None))


def levels_m_s2(w: np.ndarray, dt_s: float) -> np.ndarray:
    """W's level per axis (north, east, down), (3,): ``process_noise_accel_m_s2`` as
    ``config.controller_settings`` built W from it (W_vv = (level dt)^2)."""
    return np.sqrt(np.diagonal(np.asarray(w, float))[VEL]) / dt_s


@dataclass(frozen=True)
class ProcessNoiseFit:
    """Measured and modelled velocity error std (m/s) per horizon step ``steps`` (K,), axes
    (K, 3) NED; ``level_m_s2`` (3,) the per-axis process_noise_accel_m_s2 that matches stage
    N; ``samples`` the number of k-step windows at stage N."""

    steps: tuple[int, ...]
    measured_m_s: np.ndarray
    model_m_s: np.ndarray
    level_m_s2: np.ndarray
    samples: int


def fit_process_noise(runs: list[np.ndarray], a: np.ndarray, w: np.ndarray, level_m_s2,
                      horizon: int, steps=(1, 5, 10)) -> ProcessNoiseFit | None:
    """Compare the measured k-step velocity error with the tube's open loop (W, built at
    ``level_m_s2``: a float or (3,) per axis) at ``steps`` and the horizon; None when no run
    spans the horizon. The model's axes are decoupled, so each axis's level scales alone."""
    ks = tuple(sorted({k for k in steps if 0 < k < horizon} | {horizon}))
    meas, model = [], []
    for k in ks:
        e = k_step_errors(runs, a, k)
        if len(e) < 2:
            return None
        meas.append(e[:, VEL].std(axis=0))
        model.append(open_loop_std(a, w, k)[VEL])
    meas, model = np.array(meas), np.array(model)
    with np.errstate(divide="ignore", invalid="ignore"):
        level = np.where(model[-1] > 0, level_m_s2 * meas[-1] / model[-1], np.inf)
    return ProcessNoiseFit(ks, meas, model, level, len(e))      # e: the horizon's windows


class ModelErrorMonitor:
    """The same check live, per control cycle: the corrected model's velocity error N steps
    ahead against the tube's open-loop std under W (``fit_process_noise``'s comparison).

    ``update(r)`` takes one period's residual ``x_k - (f_d(x_{k-1}, u_{k-1}) + rho^)`` (n,)
    of consecutive controller cycles. The N-step error keeps as a sliding sum,
    ``S_k = A S_{k-1} + r_k - A^N r_{k-N}`` (= sum_j A^j r_{k-j}, j < N), in a preallocated
    ring of the last N residuals; its second moment is an exponential average with time
    constant ``window_s``, corrected for its zero start (divided by the weights' sum).
    ``ratio()`` is sqrt(that) / the model's std per velocity axis (3,), None until
    ``window_s`` of consecutive cycles: 1 means W covers the flight exactly, above 1 the tube
    expects less model error than the vehicle makes. ``reset()`` after a gap (a cycle without
    the controller). Fixed memory, two (n, n) products per update (~15 us on the development
    VM, after the setpoint is sent); never raises on bad numbers (a non-finite residual
    resets).

    Parameters
    ----------
    a : (n, n) the discrete A at hover
    w : (n, n) W per period
    horizon : N
    dt_s : control period
    window_s : averaging time constant (s)
    """

    def __init__(self, a: np.ndarray, w: np.ndarray, horizon: int, dt_s: float,
                 window_s: float = 10.0):
        self.a = np.asarray(a, float)
        self.a_n = np.linalg.matrix_power(self.a, int(horizon))
        self.horizon = int(horizon)
        self.model_std = open_loop_std(self.a, np.asarray(w, float), self.horizon)[VEL]
        self._beta = min(1.0, float(dt_s) / float(window_s))
        self._warm = int(np.ceil(float(window_s) / float(dt_s))) + self.horizon
        with np.errstate(divide="ignore"):
            self._inv_std = np.where(self.model_std > 0, 1.0 / self.model_std, np.inf)
        self._ring = np.zeros((self.horizon, self.a.shape[0]))
        self._s = np.zeros(self.a.shape[0])
        self._m2 = [0.0, 0.0, 0.0]
        self._m2_max = [0.0, 0.0, 0.0]     # the flight's largest second moment (once warm)
        self._decay = 1.0                  # (1 - beta)^updates: the average's missing weight
        self._k = 0                        # residuals since the last reset

    def reset(self) -> None:
        if self._k == 0:
            return                # nothing since the last reset (on the ground): no work
        self._ring[:] = 0.0
        self._s[:] = 0.0
        self._m2[:] = [0.0, 0.0, 0.0]
        self._decay = 1.0
        self._k = 0               # residuals since the last reset

    def update(self, r: np.ndarray) -> None:
        r = np.asarray(r, float)
        if r.shape != self._s.shape or not math.isfinite(float(r.sum())):
            self.reset()          # (a sum is non-finite when any element is)
            return
        i = self._k % self.horizon
        s = self.a @ self._s
        s += r
        s -= self.a_n @ self._ring[i]
        self._s = s
        self._ring[i] = r
        self._k += 1
        if self._k < self.horizon:
            return                # the sum does not span the horizon yet
        m2, b = self._m2, self._beta
        self._decay *= 1.0 - b
        unbias = 1.0 / (1.0 - self._decay)   # the average starts at 0: weights sum to this
        for j, v in enumerate(s[VEL].tolist()):     # three floats: cheaper than numpy here
            m = m2[j] + b * (v * v - m2[j])
            m2[j] = m
            if self._k >= self._warm and m * unbias > self._m2_max[j]:
                self._m2_max[j] = m * unbias

    def ratio(self) -> np.ndarray | None:
        """Measured / modelled N-step velocity error std per axis (3,), None while warming."""
        if self._k < self._warm:
            return None
        return np.sqrt(np.array(self._m2) * (1.0 / (1.0 - self._decay))) * self._inv_std

    @property
    def max_ratio(self) -> np.ndarray:
        """The flight's largest ratio per axis (3,) (zeros until warm)."""
        return np.sqrt(self._m2_max) * self._inv_std
