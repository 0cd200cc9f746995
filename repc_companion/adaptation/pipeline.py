"""Once-per-cycle adaptation: residual, learner update, filtered correction (paper sect. 2.4).

The daemon calls, every control cycle k::

    corr = adapt.correction(x_k, u_prev)           # low-pass-filtered ModelCorrection
    result = ctrl.step(estimate, reference, corr)
    # ... send result.u_applied ...
    status = adapt.observe(x_k, u_prev, x_prev)    # learn rho_k = x_k - x~_k at zeta_{k-1}

``x~_k = f_d(x_{k-1}, u_{k-1})`` is the nominal discrete prediction (eqs. 1-2 without rho^).
Calling ``observe`` before ``correction`` instead uses the newest sample one cycle earlier; the
order above keeps the learner update (the expensive part) off the path between the state
arriving and the command leaving, at the cost of a one-sample-older correction (both orders are
tested in closed loop). Neither call raises on bad numbers: a bad sample is rejected (learner
state untouched) and a bad prediction holds the filter.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import numpy as np

from repc_companion.adaptation.learner import Learner
from repc_companion.adaptation.lowpass import LowPassFilter
from repc_companion.adaptation.settings import AdaptationSettings
from repc_companion.adaptation.status import SampleStatus
from repc_companion.control.correction import ModelCorrection

Predictor = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Adaptation:
    """Residual learner + output low-pass filter + mapping to ``ModelCorrection``.

    Parameters
    ----------
    settings : AdaptationSettings
    learner : Learner or None
        None for ``kind = none`` (the correction is then always zero).
    predictor : callable (x (n,), u (m,)) -> x_next (n,)
        Nominal discrete model f_d.
    e_d : ndarray, shape (n, m)
        How a constant input-like disturbance d (m,) moves the state in one period (see
        ``disturbance``; B_d when the input acts on the learned rows directly). Maps the
        learned residual to rho^ = E_d d and u_c = -d.
    dt_s : float
        Control period (s).

    Attributes
    ----------
    counts : collections.Counter
        SampleStatus -> number of samples (diagnostics).
    """

    def __init__(self, settings: AdaptationSettings, learner: Learner | None,
                 predictor: Predictor, e_d: np.ndarray, dt_s: float) -> None:
        e_d = np.asarray(e_d, dtype=float)
        self.n, self.m = e_d.shape
        idx = np.asarray(settings.learned_outputs, dtype=int)
        if idx.max() >= self.n:
            raise ValueError(
                f"adaptation.learned_outputs={settings.learned_outputs!r} indexes beyond the "
                f"state dimension n={self.n}"
            )
        self.settings = settings
        self.learner = learner
        self.predictor = predictor
        self._idx = idx
        self.set_disturbance_matrix(e_d)
        self.filter = LowPassFilter(idx.shape[0], settings.lowpass_cutoff_hz, dt_s)
        self.counts: Counter[SampleStatus] = Counter()
        self.last_residual = np.zeros(idx.shape[0])

    def set_disturbance_matrix(self, e_d: np.ndarray) -> None:
        """Use a new E_d (n, m) for the mapping (e.g. a nonlinear model re-linearized)."""
        e_d = np.asarray(e_d, dtype=float)
        if e_d.shape != (self.n, self.m) or not np.isfinite(e_d).all():
            raise ValueError(f"e_d must be a finite ({self.n}, {self.m}) matrix, got {e_d!r}")
        self.e_d = e_d
        # d = pinv(E_d rows) rho_learned: least-squares input-like disturbance (m, p)
        self._d_from_rho = np.linalg.pinv(e_d[self._idx, :])

    @property
    def enabled(self) -> bool:
        return self.learner is not None

    def _zeta(self, x: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """(x (n,), u (m,)) -> zeta (n + m,) or None if shapes/values are bad."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape != (self.n,) or u.shape != (self.m,):
            return None
        return np.concatenate([x, u])

    def observe(self, x_k: np.ndarray, u_prev: np.ndarray, x_prev: np.ndarray) -> SampleStatus:
        """Learn from the transition (x_prev, u_prev) -> x_k. Returns the sample's status."""
        status = self._observe(x_k, u_prev, x_prev)
        self.counts[status] += 1
        return status

    def _observe(self, x_k, u_prev, x_prev) -> SampleStatus:
        if self.learner is None:
            return SampleStatus.DISABLED
        zeta = self._zeta(x_prev, u_prev)
        x_k = np.asarray(x_k, dtype=float)
        if zeta is None or x_k.shape != (self.n,):
            return SampleStatus.REJECTED_SHAPE
        if not (np.isfinite(zeta).all() and np.isfinite(x_k).all()):
            return SampleStatus.REJECTED_NONFINITE
        x_pred = np.asarray(self.predictor(zeta[: self.n], zeta[self.n :]), dtype=float)
        rho = x_k[self._idx] - x_pred[self._idx]  # rho_k = x_k - x~_k on the learned rows
        if not np.isfinite(rho).all():
            return SampleStatus.REJECTED_NONFINITE
        if np.abs(rho).max() > self.settings.max_abs_residual:
            return SampleStatus.REJECTED_OUTLIER  # e.g. right after an estimator reset
        self.last_residual = rho
        return self.learner.update(zeta, rho)

    def correction(self, x_k: np.ndarray, u_prev: np.ndarray) -> ModelCorrection:
        """Filtered correction for this cycle; call exactly once per cycle (steps the filter).

        The learner is queried at zeta = (x_k, u_prev): the input about to be applied is not
        known yet, and the previous one is its best proxy at 100 Hz.
        """
        if self.learner is None:
            return ModelCorrection.zero(self.n, self.m)
        return self._to_correction(self.filter.step(self._raw(x_k, u_prev)))

    def look_ahead(self, x_k: np.ndarray, u_prev: np.ndarray
                   ) -> tuple[ModelCorrection, np.ndarray | None]:
        """The correction a cycle at (``x_k``, ``u_prev``) would get, without stepping the
        filter, and the filter state it assumes (p,) (None without a learner). The cycle that
        uses it calls :meth:`commit` with that state instead of :meth:`correction`, so the
        filter steps once a cycle whether or not the look-ahead was used."""
        if self.learner is None:
            return ModelCorrection.zero(self.n, self.m), None
        y = self.filter.peek(self._raw(x_k, u_prev))
        return self._to_correction(y), y

    def commit(self, y: np.ndarray | None) -> None:
        """This cycle uses the :meth:`look_ahead` that assumed filter state ``y``."""
        if y is not None:
            self.filter.load(y)

    def _raw(self, x_k, u_prev) -> np.ndarray:
        """The learner's prediction at (x_k, u_prev), clipped (the filter's output when it
        has none: the filter holds)."""
        zeta = self._zeta(x_k, u_prev)
        raw = None
        if zeta is not None and np.isfinite(zeta).all():
            raw = self.learner.predict(zeta)
        if raw is None or not np.isfinite(raw).all():
            raw = self.filter.y  # hold: the filter output stays where it is
        lim = self.settings.max_abs_residual
        return np.clip(raw, -lim, lim)

    def _to_correction(self, rho_learned: np.ndarray) -> ModelCorrection:
        """Learned residual (p,) -> ModelCorrection (rho^ (n,), u_c (m,))."""
        if self.settings.mapping == "input_disturbance":
            return ModelCorrection.from_input_disturbance(self.e_d, self._d_from_rho @ rho_learned)
        rho_full = np.zeros(self.n)
        rho_full[self._idx] = rho_learned
        return ModelCorrection.from_residual(self.e_d, rho_full)

    def diagnostics(self) -> dict:
        """Plain-data snapshot for telemetry: kind, sample counts, filtered output, learner size.

        ``filtered`` is the learned residual after the low-pass filter (p,), as a list;
        ``fields`` (LWPR) and ``samples`` (ISSGPR) are present when the learner has them;
        ``impl`` is the implementation of the learner step (``c``, ``numpy``, or ``none``).
        """
        out = {
            "kind": self.settings.kind,
            "impl": getattr(self.learner, "impl", "numpy") if self.learner else "none",
            "counts": {str(k): v for k, v in self.counts.items()},
            "filtered": self.filter.y.tolist(),
            "last_residual": np.asarray(self.last_residual).tolist(),
        }
        for attr, key in (("n_fields", "fields"), ("n_samples", "samples")):
            if hasattr(self.learner, attr):
                out[key] = int(getattr(self.learner, attr))
        return out

    def reset(self, clear: bool = False) -> None:
        """Reset hook (e.g. after an estimator reset or a mode change).

        ``clear=False`` re-anchors: the learned model and the filtered output are kept, only
        transient state (the observer's predictor error) is dropped. ``clear=True`` forgets
        everything learned and zeros the filter, so the correction restarts from zero.
        """
        if self.learner is not None:
            self.learner.reset(clear=clear)
        if clear:
            self.filter.reset()
            self.last_residual = np.zeros(self._idx.shape[0])
