"""The regularized Gram matrix ``G = lam I + sum_i phi_i phi_i^T`` of recursive least squares.

Two interchangeable representations with O(s^2) work per added feature vector (s = size):

``CholeskyGram``
    Keeps the upper-triangular factor ``R`` with ``R^T R = G`` and updates it by a rank-1
    QR step of ``[R; phi^T]`` (LAPACK ``dtpqrt``), as Gijsberts and Metta (2013) do.
``InverseGram``
    Keeps ``P = G^-1`` and updates it by Sherman-Morrison (BLAS ``dsymv``/``dsyr``).

``PackedInverseGram``
    ``P`` in packed upper-triangle storage with one pending rank-1 term, ``P = P_stored -
    c v v^T``; updated only by the compiled ISSGPR kernel (``_kernels.c``), which folds the
    pending term into the triangle in the same sweep that computes ``P phi``.

Both give the gain ``k = G_new^-1 phi`` that turns ridge regression into an exact recursion:
``w_new = w + k (y - phi^T w)``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas, lapack

_TPQRT_BLOCK = 32  # LAPACK block size for dtpqrt (measured: 1 is ~4x slower at s = 400)


class CholeskyGram:
    """``G`` through its Cholesky factor ``R`` (upper, Fortran order, shape (s, s))."""

    def __init__(self, size: int, reg: float) -> None:
        self.size = size
        self.reg = float(reg)
        self._r = np.asfortranarray(np.sqrt(self.reg) * np.eye(size))
        self._row = np.zeros((1, size), order="F")
        self._block = min(_TPQRT_BLOCK, size)

    def add(self, phi: np.ndarray) -> np.ndarray | None:
        """``G += phi phi^T`` (phi (s,), finite); returns ``k = G_new^-1 phi`` (s,)."""
        self._row[0, :] = phi
        r, _, _, info = lapack.dtpqrt(0, self._block, self._r, self._row, overwrite_a=1,
                                      overwrite_b=1)
        if info != 0:  # cannot happen for finite input; keep the contract anyway
            return None
        self._r = r
        return self.solve(phi)

    def solve(self, v: np.ndarray) -> np.ndarray:
        """``G^-1 v`` for v (s,): two triangular solves."""
        z = blas.dtrsv(self._r, v, trans=1)
        return blas.dtrsv(self._r, z, overwrite_x=1)

    def quad(self, phi: np.ndarray) -> float:
        """``phi^T G^-1 phi = |R^-T phi|^2``."""
        z = blas.dtrsv(self._r, phi, trans=1)
        return float(z @ z)

    def matrix(self) -> np.ndarray:
        """``G`` itself (s, s) (diagnostics and tests only)."""
        r = np.triu(self._r)
        return r.T @ r

    def reset(self) -> None:
        self._r[:] = 0.0
        self._r[np.diag_indices(self.size)] = np.sqrt(self.reg)


class InverseGram:
    """``G`` through ``P = G^-1`` (symmetric, upper triangle valid, Fortran order (s, s))."""

    def __init__(self, size: int, reg: float) -> None:
        self.size = size
        self.reg = float(reg)
        self._p = np.asfortranarray(np.eye(size) / self.reg)

    def add(self, phi: np.ndarray) -> np.ndarray | None:
        """``G += phi phi^T``; returns ``k = G_new^-1 phi`` or None (state unchanged)."""
        p_phi = blas.dsymv(1.0, self._p, phi)
        den = 1.0 + float(phi @ p_phi)  # >= 1 in exact arithmetic
        if not (np.isfinite(den) and den >= 0.5):
            return None
        self._p = blas.dsyr(-1.0 / den, p_phi, a=self._p, overwrite_a=1)
        return p_phi / den  # Sherman-Morrison: G_new^-1 phi = P phi / (1 + phi^T P phi)

    def solve(self, v: np.ndarray) -> np.ndarray:
        return blas.dsymv(1.0, self._p, v)

    def quad(self, phi: np.ndarray) -> float:
        return float(phi @ blas.dsymv(1.0, self._p, phi))

    def matrix(self) -> np.ndarray:
        p = np.triu(self._p) + np.triu(self._p, 1).T
        return np.linalg.inv(p)

    def reset(self) -> None:
        self._p[:] = 0.0
        self._p[np.diag_indices(self.size)] = 1.0 / self.reg


class PackedInverseGram:
    """``P = G^-1`` as the compiled ISSGPR kernel keeps it (the kernel updates it in place).

    Attributes
    ----------
    packed : ndarray, shape (s (s + 1) / 2,)
        Stored upper triangle, column after column (column j: ``P[0..j, j]``).
    pending_v : ndarray, shape (s,)
    pending_c : ndarray, shape (1,)
        The rank-1 term not yet folded in: ``P = P_stored - c v v^T`` (c = 0: none).
    """

    def __init__(self, size: int, reg: float, packed: np.ndarray | None = None) -> None:
        self.size = size
        self.reg = float(reg)
        self.packed = np.zeros(size * (size + 1) // 2) if packed is None else packed
        self.pending_v = np.zeros(size)
        self.pending_c = np.zeros(1)
        self._diag = np.arange(size) * (np.arange(size) + 3) // 2  # offsets of P[j, j]
        self.reset()

    def inverse(self) -> np.ndarray:
        """``P`` itself (s, s), pending term included (diagnostics and tests only)."""
        rows, cols = np.triu_indices(self.size)
        order = np.lexsort((rows, cols))  # column-major order of the packed storage
        p = np.zeros((self.size, self.size))
        p[rows[order], cols[order]] = self.packed
        p = p + np.triu(p, 1).T
        return p - self.pending_c[0] * np.outer(self.pending_v, self.pending_v)

    def solve(self, v: np.ndarray) -> np.ndarray:
        return self.inverse() @ v

    def quad(self, phi: np.ndarray) -> float:
        return float(phi @ self.solve(phi))

    def matrix(self) -> np.ndarray:
        return np.linalg.inv(self.inverse())

    def reset(self) -> None:
        self.packed[:] = 0.0
        self.packed[self._diag] = 1.0 / self.reg
        self.pending_v[:] = 0.0
        self.pending_c[:] = 0.0
