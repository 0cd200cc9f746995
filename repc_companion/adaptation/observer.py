"""L1-style Luenberger disturbance observer (paper sect. 2.4.3; Wang et al. 2013).

Purely reactive: it ignores zeta and tracks the residual of the learned state components.
With the nominal prediction x~_k = f_d(x_{k-1}, u_{k-1}) (eq. 1), the state predictor, its
error and the adaptation law are, per learned component,

    xhat_k   = x~_k + rhohat_{k-1} + a e_{k-1}      (predictor with error feedback, a = e^{-dt/tau})
    e_k      = xhat_k - x_k = rhohat_{k-1} + a e_{k-1} - rho_k
    rhohat_k = rhohat_{k-1} - g e_k                 (adaptation, g = Gamma dt)

For a constant residual the errors (e, rhohat - rho) evolve by [[a, 1], [-g a, 1 - g]], with
characteristic polynomial z^2 - (1 + a - g) z + a: stable iff 0 < g < 2 (1 + a) (Jury). The
output still passes through the pipeline's low-pass filter (the L1 C(s)) before the controller.
"""

from __future__ import annotations

import math

import numpy as np

from repc_companion.adaptation.settings import ObserverSettings
from repc_companion.adaptation.status import SampleStatus


def observer_poles(gain: float, pole: float) -> np.ndarray:
    """Eigenvalues (2,) of the observer error dynamics for discrete gain g and pole a."""
    return np.roots([1.0, -(1.0 + pole - gain), pole])


def discrete_parameters(settings: ObserverSettings, dt_s: float) -> tuple[float, float]:
    """``(g, a)`` at period ``dt_s``; ValueError naming the field if g leaves (0, 2(1+a))."""
    tau = settings.predictor_time_constant_s
    a = math.exp(-dt_s / tau) if tau > 0.0 else 0.0
    g = settings.gain_per_s * dt_s
    g_max = 2.0 * (1.0 + a)
    if not 0.0 < g < g_max:
        raise ValueError(
            f"observer.gain_per_s={settings.gain_per_s!r} gives g = gain * dt = {g:.4g}, outside "
            f"the stable range (0, {g_max:.4g}) at dt_s={dt_s:g}; use < {g_max / dt_s:.4g} 1/s"
        )
    return g, a


class LuenbergerObserver:
    """Residual observer for p components (the ``Learner`` interface; zeta is ignored)."""

    def __init__(self, settings: ObserverSettings, n_inputs: int, n_outputs: int,
                 dt_s: float) -> None:
        self.settings = settings
        self.n_inputs, self.n_outputs = n_inputs, n_outputs
        self.gain, self.pole = discrete_parameters(settings, dt_s)
        self.rho_hat = np.zeros(n_outputs)  # (p,) residual estimate, state units per period
        self.error = np.zeros(n_outputs)  # (p,) predictor error e_k

    def update(self, zeta: np.ndarray, rho: np.ndarray) -> SampleStatus:
        if not np.isfinite(rho).all():
            self.error[:] = 0.0  # the predictor chain is broken; keep the estimate
            return SampleStatus.REJECTED_NONFINITE
        self.error = self.rho_hat + self.pole * self.error - rho
        self.rho_hat = self.rho_hat - self.gain * self.error
        return SampleStatus.ACCEPTED

    def predict(self, zeta: np.ndarray) -> np.ndarray:
        return self.rho_hat.copy()

    def reset(self, clear: bool) -> None:
        """Re-anchor: drop the predictor error (keep the estimate); clear: zero both."""
        self.error[:] = 0.0
        if clear:
            self.rho_hat[:] = 0.0
