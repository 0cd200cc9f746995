"""NaN-aware unpacking of MAVLink upper-triangle covariances (pure).

MAVLink sends a symmetric n x n covariance as its upper triangle, row-major
(``n (n + 1) / 2`` floats: (0,0), (0,1) .. (0,n-1), (1,1), (1,2) ..). Conventions handled:

* first element NaN: covariance unknown (MAVLink's documented marker) -> ``None``;
* NaN (or inf, or negative) on the diagonal: unusable -> ``None`` with a reason;
* NaN off-diagonals (PX4 fills only the diagonal): set to 0, ``full = False``;
* not positive semi-definite (after the above): matrix kept, ``psd = False`` with a reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Relative tolerance of the PSD test: min eigenvalue >= -PSD_RTOL * max(1, max |diag|).
PSD_RTOL = 1e-9


@dataclass(frozen=True, slots=True)
class CovarianceInfo:
    """How a reported covariance was interpreted.

    Attributes
    ----------
    known : bool
        A matrix was produced (False: the sender marked it unknown or the diagonal is unusable).
    full : bool
        Every off-diagonal element was reported (False: NaN off-diagonals were replaced by 0).
    psd : bool
        The matrix is symmetric positive semi-definite (False when unknown).
    reason : str
        Empty when ``known and psd``; otherwise why not.
    """

    known: bool
    full: bool
    psd: bool
    reason: str = ""

    @property
    def usable(self) -> bool:
        """True when the matrix exists and is PSD."""
        return self.known and self.psd


UNKNOWN_FIRST_NAN = CovarianceInfo(False, False, False, "unknown: first element NaN")


def triangle_length(n: int) -> int:
    """Number of floats in the upper triangle of an n x n matrix."""
    return n * (n + 1) // 2


_INDEX_CACHE: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _indices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, positions of the diagonal in the triangle) for size n, cached."""
    idx = _INDEX_CACHE.get(n)
    if idx is None:
        rows, cols = np.triu_indices(n)
        idx = (rows, cols, np.flatnonzero(rows == cols))
        _INDEX_CACHE[n] = idx
    return idx


def unpack_upper_triangle(values, n: int) -> tuple[np.ndarray | None, CovarianceInfo]:
    """Rebuild a symmetric (n, n) covariance from its row-major upper triangle.

    Parameters
    ----------
    values : sequence of float, length n (n + 1) / 2
        The MAVLink covariance field.
    n : int
        Matrix size (6 for ODOMETRY, 9 for LOCAL_POSITION_NED_COV).

    Returns
    -------
    cov : ndarray (n, n) float64, read-only, or None
        None when ``info.known`` is False.
    info : CovarianceInfo
    """
    rows, cols, dpos = _indices(n)
    fast = _diagonal_fast_path(values, n, dpos)
    if fast is not None:
        return fast
    tri = np.array(values, dtype=np.float64)
    if tri.shape != rows.shape:
        raise ValueError(f"expected {rows.size} covariance floats, got {tri.shape}")
    if tri[0] != tri[0]:  # NaN
        return None, UNKNOWN_FIRST_NAN
    diag = tri[dpos]
    if not np.isfinite(diag).all():
        return None, CovarianceInfo(False, False, False, "non-finite value on the diagonal")
    if (diag < 0.0).any():
        return None, CovarianceInfo(False, False, False, "negative variance on the diagonal")
    bad = ~np.isfinite(tri)
    full = not bad.any()
    if not full:
        tri[bad] = 0.0
    cov = np.empty((n, n))
    cov[rows, cols] = tri
    cov[cols, rows] = tri
    tri[dpos] = 0.0
    if not tri.any():  # diagonal matrix with a non-negative diagonal: PSD, no eig needed
        psd, reason = True, ""
    else:
        scale = max(1.0, float(diag.max()))
        min_eig = float(np.linalg.eigvalsh(cov)[0])
        psd = min_eig >= -PSD_RTOL * scale
        reason = "" if psd else f"not positive semi-definite (min eigenvalue {min_eig:.3g})"
    cov.setflags(write=False)
    return cov, CovarianceInfo(True, full, psd, reason)


_DIAG_POS: dict[int, tuple[tuple[int, ...], tuple[int, ...]]] = {}


def _diagonal_fast_path(values, n: int, dpos: np.ndarray):
    """The common case on the latency path, in plain floats (no array until the result): a
    finite non-negative diagonal whose off-diagonals are all NaN (PX4) or all zero. Returns
    what the general path would, or None to take the general path."""
    pos = _DIAG_POS.get(n)
    if pos is None:
        d = tuple(int(k) for k in dpos)
        pos = _DIAG_POS[n] = (d, tuple(k for k in range(triangle_length(n)) if k not in d))
    dpos_t, off_t = pos
    if len(values) != len(dpos_t) + len(off_t):
        return None
    diag = [float(values[k]) for k in dpos_t]
    if not all(math.isfinite(v) and v >= 0.0 for v in diag):
        return None
    off = [float(values[k]) for k in off_t]
    if off and all(v != v for v in off):   # NaN off-diagonals: not reported
        full = False
    elif all(v == 0.0 for v in off):
        full = True
    else:
        return None
    cov = np.diag(diag)
    cov.setflags(write=False)
    return cov, CovarianceInfo(True, full, True, "")


def pack_upper_triangle(cov: np.ndarray) -> list[float]:
    """Inverse of :func:`unpack_upper_triangle`: (n, n) -> list of n (n + 1) / 2 floats."""
    cov = np.asarray(cov, dtype=np.float64)
    if cov.ndim != 2 or cov.shape[0] != cov.shape[1]:
        raise ValueError(f"covariance must be square, got {cov.shape}")
    return cov[np.triu_indices(cov.shape[0])].tolist()
