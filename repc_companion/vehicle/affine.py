"""Continuous affine models ``x_dot = A_c x + B_c u + e_c`` (the linear case of the
``DynamicsModel`` interface): one implementation of f, Jacobians and affine terms."""

from __future__ import annotations

import numpy as np

from repc_companion.vehicle.base import DynamicsModel


class AffineModel(DynamicsModel):
    """Subclasses call ``_set_affine(a_c (n,n), b_c (n,m), e_c (n,))`` in ``__init__``."""

    is_linear = True

    def _set_affine(self, a_c: np.ndarray, b_c: np.ndarray, e_c: np.ndarray) -> None:
        self._a_c, self._b_c, self._e_c = a_c, b_c, e_c
        for arr in (a_c, b_c, e_c):
            arr.setflags(write=False)

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``A_c x + B_c u + e_c``: x (n,), u (m,) -> (n,)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape != (self.n,) or u.shape != (self.m,):
            raise ValueError(f"expected x ({self.n},), u ({self.m},), got {x.shape}, {u.shape}")
        return self._a_c @ x + self._b_c @ u + self._e_c

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A_c (n, n), B_c (n, m))``, constant."""
        return self._a_c.copy(), self._b_c.copy()

    def affine_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A_c, B_c, e_c)`` with ``f = A_c x + B_c u + e_c``."""
        return self._a_c.copy(), self._b_c.copy(), self._e_c.copy()
