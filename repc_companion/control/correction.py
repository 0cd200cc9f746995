"""How a learned model correction enters the controller (paper eq. 2's rho^ and eq. 11's u_c).

A learner/observer (``repc_companion.adaptation``) predicts the per-step state residual
``rho_hat`` (x_k - x~_k, in state units per control period). The controller adds it to the
model's constant term c~ (DESIGN.md 2.1). When the residual is explained by an input-like
disturbance d (for the quadrotor an acceleration in m/s^2), ``u_comp`` = -d is the input that
cancels it; the QP then penalizes ``u - u_comp`` instead of ``u`` so that compensating model
error is not penalized (eq. 11).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ModelCorrection:
    """A filtered model correction for one control cycle.

    Attributes
    ----------
    rho_hat : ndarray, shape (n,)
        Predicted per-step state residual added to c~ (units of the state per period).
    u_comp : ndarray, shape (m,)
        Input deviation from u* that cancels the learned disturbance (zeros if none).
    """

    rho_hat: np.ndarray
    u_comp: np.ndarray

    @staticmethod
    def zero(n: int, m: int) -> ModelCorrection:
        return ModelCorrection(np.zeros(n), np.zeros(m))

    @staticmethod
    def from_input_disturbance(b_d: np.ndarray, d: np.ndarray) -> ModelCorrection:
        """Correction for a disturbance ``d`` (shape (m,)) that enters like the input.

        ``b_d`` is the discrete input matrix B (shape (n, m)): one period of a constant
        disturbance moves the state by ``B d``; the cancelling input is ``-d``.
        """
        d = np.asarray(d, dtype=float)
        return ModelCorrection(np.asarray(b_d, dtype=float) @ d, -d)

    @staticmethod
    def from_residual(b_d: np.ndarray, rho_hat: np.ndarray) -> ModelCorrection:
        """Correction from a state residual: ``u_comp`` = -(least-squares d with B d = rho).

        ``b_d`` shape (n, m), ``rho_hat`` shape (n,). The full residual still enters c~; only
        its input-explainable part is compensated without penalty.
        """
        rho_hat = np.asarray(rho_hat, dtype=float)
        d, *_ = np.linalg.lstsq(np.asarray(b_d, dtype=float), rho_hat, rcond=None)
        return ModelCorrection(rho_hat, -d)

    def is_finite(self) -> bool:
        return bool(np.isfinite(self.rho_hat).all() and np.isfinite(self.u_comp).all())
