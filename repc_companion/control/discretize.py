"""Discretization and linearization of a continuous model (DESIGN.md 2.1).

Linear models use the exact zero-order hold (matrix exponential of the augmented system);
nonlinear models use one RK4 step whose Jacobians are propagated through the four stages by
the chain rule, so (A, B) are the exact derivatives of the discrete map that is simulated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from repc_companion.vehicle.base import DynamicsModel


@dataclass(frozen=True)
class DiscreteModel:
    """Discrete affine model about (x*, u*): x+ ~= x* + A (x - x*) + B (u - u*) + c0  (eq. 2).

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    c0 : ndarray, shape (n,)
        ``f_d(x*, u*) - x*``: the constant term of the expansion (without the learned rho^).
    x_lin, u_lin : ndarray, shapes (n,), (m,)
        The linearization point.
    """

    A: np.ndarray
    B: np.ndarray
    c0: np.ndarray
    x_lin: np.ndarray
    u_lin: np.ndarray


def zoh(a_c: np.ndarray, b_c: np.ndarray, e_c: np.ndarray, dt_s: float):
    """Exact zero-order hold of x_dot = a_c x + b_c u + e_c over ``dt_s``.

    Returns (A (n,n), B (n,m), e (n,)) with x+ = A x + B u + e.
    """
    n, m = b_c.shape
    aug = np.zeros((n + m + 1, n + m + 1))
    aug[:n, :n] = a_c
    aug[:n, n : n + m] = b_c
    aug[:n, n + m] = e_c
    phi = expm(aug * dt_s)
    return phi[:n, :n].copy(), phi[:n, n : n + m].copy(), phi[:n, n + m].copy()


def rk4_with_jacobians(model: DynamicsModel, x: np.ndarray, u: np.ndarray, dt_s: float):
    """One RK4 step and its exact Jacobians.

    Returns (x_next (n,), A = dx_next/dx (n,n), B = dx_next/du (n,m)).
    """
    n, m = model.n, model.m
    eye = np.eye(n)
    h = dt_s
    k1 = model.f(x, u)
    f1x, f1u = model.jacobians(x, u)
    d1x, d1u = f1x, f1u

    x2 = x + 0.5 * h * k1
    k2 = model.f(x2, u)
    f2x, f2u = model.jacobians(x2, u)
    d2x = f2x @ (eye + 0.5 * h * d1x)
    d2u = f2x @ (0.5 * h * d1u) + f2u

    x3 = x + 0.5 * h * k2
    k3 = model.f(x3, u)
    f3x, f3u = model.jacobians(x3, u)
    d3x = f3x @ (eye + 0.5 * h * d2x)
    d3u = f3x @ (0.5 * h * d2u) + f3u

    x4 = x + h * k3
    k4 = model.f(x4, u)
    f4x, f4u = model.jacobians(x4, u)
    d4x = f4x @ (eye + h * d3x)
    d4u = f4x @ (h * d3u) + f4u

    x_next = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    a = eye + (h / 6.0) * (d1x + 2 * d2x + 2 * d3x + d4x)
    b = (h / 6.0) * (d1u + 2 * d2u + 2 * d3u + d4u)
    assert b.shape == (n, m)
    return x_next, a, b


class Discretizer:
    """Discretizes one model at a fixed period; caches the ZOH of linear models.

    ``version`` changes exactly when (A, B) change, so the controller can key its caches on it.
    """

    def __init__(self, model: DynamicsModel, dt_s: float):
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be a positive number, got {dt_s!r}")
        self.model = model
        self.dt_s = float(dt_s)
        self.version = 0
        self._zoh = None
        self._last_ab: tuple[np.ndarray, np.ndarray] | None = None
        if model.is_linear:
            a_c, b_c, e_c = model.affine_terms()
            self._zoh = zoh(np.asarray(a_c, float), np.asarray(b_c, float),
                            np.asarray(e_c, float), self.dt_s)

    @property
    def affine_zoh(self):
        """(A (n, n), B (n, m), e (n,)) of x+ = A x + B u + e for a linear model (then the
        linearization about any point is c0 = A x + B u + e - x), else None."""
        return self._zoh

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The nominal one-period prediction f_d(x, u), shape (n,)."""
        if self._zoh is not None:
            a, b, e = self._zoh
            return a @ x + b @ u + e
        return rk4_with_jacobians(self.model, x, u, self.dt_s)[0]

    def linearize(self, x_lin: np.ndarray, u_lin: np.ndarray) -> DiscreteModel:
        """(A, B, c0) of the discrete map about (x_lin, u_lin)."""
        if self._zoh is not None:
            a, b, e = self._zoh
            c0 = a @ x_lin + b @ u_lin + e - x_lin
        else:
            x_next, a, b = rk4_with_jacobians(self.model, x_lin, u_lin, self.dt_s)
            c0 = x_next - x_lin
            last = self._last_ab
            if last is None or not (np.array_equal(last[0], a) and np.array_equal(last[1], b)):
                self.version += 1
                self._last_ab = (a, b)
        return DiscreteModel(a, b, c0, x_lin, u_lin)


def discretize(model: DynamicsModel, x_lin, u_lin, dt_s: float) -> DiscreteModel:
    """One-shot (A, B, c0) of ``model`` about (x_lin, u_lin) at period ``dt_s``."""
    return Discretizer(model, dt_s).linearize(np.asarray(x_lin, float), np.asarray(u_lin, float))


def predict(model: DynamicsModel, x, u, dt_s: float) -> np.ndarray:
    """One-shot nominal prediction f_d(x, u) (exact ZOH for linear models, RK4 otherwise)."""
    return Discretizer(model, dt_s).predict(np.asarray(x, float), np.asarray(u, float))
