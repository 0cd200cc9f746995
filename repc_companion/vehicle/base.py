"""The dynamics-model interface every vehicle model implements (pure, no I/O).

A model is continuous time: ``x_dot = f(x, u)``. The control layer discretizes it (exact
zero-order hold when ``is_linear``; RK4 with Jacobians otherwise) and linearizes it about the
nominal point each cycle (DESIGN.md section 2.1).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class DynamicsModel(ABC):
    """Continuous-time dynamics ``x_dot = f(x, u)``.

    Attributes
    ----------
    n, m : int
        State and input dimensions.
    state_names, input_names : tuple[str, ...]
        Names with units, e.g. ``"vel_n_m_s"``; lengths n and m.
    is_linear : bool
        True when f is affine in (x, u): ``f = A_c x + B_c u + e_c``. The control layer then
        uses the exact zero-order hold and caches everything that depends on (A, B).
    """

    n: int
    m: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    is_linear: bool = False

    @abstractmethod
    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State derivative. ``x`` shape (n,), ``u`` shape (m,) -> shape (n,)."""

    @abstractmethod
    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(df/dx, df/du)`` at (x, u): shapes (n, n) and (n, m)."""

    @abstractmethod
    def nominal_input(self, x: np.ndarray) -> np.ndarray:
        """The input u* about which the QP is written (hover for a multirotor). Shape (m,)."""

    def affine_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For linear models: ``(A_c, B_c, e_c)`` with f = A_c x + B_c u + e_c.

        Shapes (n, n), (n, m), (n,). Nonlinear models raise ``NotImplementedError``.
        """
        raise NotImplementedError(f"{type(self).__name__} is not linear")
