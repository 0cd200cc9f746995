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
import operator
import struct
from collections.abc import Callable, Sequence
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


#: Interpretations without a matrix problem, shared (the dataclass is frozen).
KNOWN_FULL = CovarianceInfo(True, True, True, "")
KNOWN_PARTIAL = CovarianceInfo(True, False, True, "")
NON_FINITE_DIAGONAL = CovarianceInfo(False, False, False, "non-finite value on the diagonal")
NEGATIVE_DIAGONAL = CovarianceInfo(False, False, False, "negative variance on the diagonal")


def _tuple_getter(indices: tuple[int, ...]) -> Callable[[Sequence], tuple]:
    """``itemgetter`` that returns a tuple for any number of indices (0 and 1 included)."""
    if not indices:
        return lambda _s: ()
    if len(indices) == 1:
        i = indices[0]
        return lambda s: (s[i],)
    return operator.itemgetter(*indices)


_STRUCTS: dict[int, struct.Struct] = {}


def readonly_array(values: Sequence[float]) -> np.ndarray:
    """Read-only float64 array (k,) of the ``k`` numbers ``values`` (backed by immutable bytes:
    cheaper than ``np.array`` + ``setflags``; views of it are read-only too)."""
    k = len(values)
    packer = _STRUCTS.get(k)
    if packer is None:
        packer = _STRUCTS[k] = struct.Struct(f"<{k}d")
    return np.frombuffer(packer.pack(*values))


@dataclass(frozen=True, slots=True)
class _Layout:
    """The n (n + 1) / 2 triangle of an n x n matrix: its length, getters of the diagonal and
    of the off-diagonals, zeros for every off-diagonal, and the getter of the row-major matrix
    (n * n) out of ``diag + off``."""

    length: int
    diagonal: Callable[[Sequence], tuple]
    off_diagonal: Callable[[Sequence], tuple]
    zero_off_diagonal: tuple[float, ...]
    square: Callable[[Sequence], tuple]


_LAYOUTS: dict[int, _Layout] = {}


def _layout(n: int) -> _Layout:
    lay = _LAYOUTS.get(n)
    if lay is None:
        tri = [(i, j) for i in range(n) for j in range(i, n)]
        diagonal = tuple(k for k, (i, j) in enumerate(tri) if i == j)
        off = tuple(k for k, (i, j) in enumerate(tri) if i != j)
        # position in diag + off of each (i, j) of the row-major matrix
        in_off = {tri[k]: n + m for m, k in enumerate(off)}
        square = tuple(i if i == j else in_off[min(i, j), max(i, j)]
                       for i in range(n) for j in range(n))
        lay = _LAYOUTS[n] = _Layout(len(tri), _tuple_getter(diagonal), _tuple_getter(off),
                                    (0.0,) * len(off), _tuple_getter(square))
    return lay


try:  # the LAPACK gufunc behind np.linalg.eigvalsh, without its per-call wrapper overhead
    from numpy.linalg import _umath_linalg

    _EIGVALSH_LO = _umath_linalg.eigvalsh_lo
except (ImportError, AttributeError):  # pragma: no cover - other numpy layouts
    _EIGVALSH_LO = None


def min_eigenvalue(cov: np.ndarray) -> float:
    """Smallest eigenvalue of the finite symmetric (n, n) ``cov`` (``np.linalg.eigvalsh``,
    lower triangle), through the gufunc directly when this numpy has it."""
    if _EIGVALSH_LO is not None:
        w = float(_EIGVALSH_LO(cov, signature="d->d")[0])
        if w == w:
            return w
    return float(np.linalg.eigvalsh(cov)[0])   # raises LinAlgError on non-convergence


_mul = operator.mul


def has_cholesky(square: Sequence[float], n: int, shift: float) -> bool:
    """True when the symmetric ``square`` (n * n, row-major) plus ``shift`` I has a Cholesky
    factor in floating point (every pivot > 0; plain floats, no LAPACK)."""
    rows: list[list[float]] = []
    for j in range(n):
        base = j * n
        lj: list[float] = []
        for k in range(j):
            lk = rows[k]
            lj.append((square[base + k] - sum(map(_mul, lj, lk))) / lk[k])
        pivot = square[base + j] + shift - sum(map(_mul, lj, lj))
        if not pivot > 0.0:  # also NaN (overflow)
            return False
        lj.append(math.sqrt(pivot))
        rows.append(lj)
    return True


def gershgorin_lower_bound(square: Sequence[float], n: int) -> float:
    """Gershgorin's lower bound min_i (C_ii - sum_j!=i |C_ij|) on the eigenvalues of the
    symmetric ``square`` (n * n, row-major) whose diagonal is >= 0."""
    return min([2.0 * square[i * (n + 1)] - sum(map(abs, square[i * n:i * n + n]))
                for i in range(n)])


#: A Gershgorin bound >= -(1 - _CERT_MARGIN) tol or a Cholesky factor of
#: C + (1 - _CERT_MARGIN) tol I prove min eig(C) > -tol beyond the rounding of these sums and
#: of LAPACK's eigenvalues (~1e-14 relative for n <= 9, the margin is 1e-11): they never say
#: PSD where eigvalsh would not.
_CERT_MARGIN = 1e-2


def _numbers(values, length: int) -> Sequence:
    """``values`` itself when a list/tuple of ``length``; other sequences via numpy."""
    if type(values) is tuple or type(values) is list:
        if len(values) != length:
            raise ValueError(f"expected {length} covariance floats, got {(len(values),)}")
        return values
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (length,):
        raise ValueError(f"expected {length} covariance floats, got {arr.shape}")
    return arr.tolist()


_isfinite = math.isfinite


def unpack_upper_triangle_square(values, n: int) -> tuple[tuple[float, ...] | None,
                                                           CovarianceInfo]:
    """:func:`unpack_upper_triangle` without the array: the matrix as n * n plain floats,
    row-major (None when ``info.known`` is False), for callers that build one array of
    several parts.

    The PSD test (min eigenvalue >= -PSD_RTOL max(1, max diag), only when an off-diagonal is
    non-zero) first tries a Cholesky factor of the matrix shifted by just under that
    tolerance, in plain floats; only when there is none do the eigenvalues decide (and give
    the reason).
    """
    lay = _LAYOUTS.get(n) or _layout(n)
    tri = _numbers(values, lay.length)
    if tri[0] != tri[0]:  # NaN
        return None, UNKNOWN_FIRST_NAN
    diag = lay.diagonal(tri)
    if not all(map(_isfinite, diag)):
        return None, NON_FINITE_DIAGONAL
    if min(diag) < 0.0:
        return None, NEGATIVE_DIAGONAL
    off = lay.off_diagonal(tri)
    full = all(map(_isfinite, off))
    if full:
        info = KNOWN_FULL
    else:  # NaN (or inf) off-diagonals: not reported
        info = KNOWN_PARTIAL
        off = (tuple([v if v - v == 0.0 else 0.0 for v in off]) if any(map(_isfinite, off))
               else lay.zero_off_diagonal)
    square = lay.square(diag + off)
    if any(off):  # a diagonal matrix with a non-negative diagonal is PSD: no test
        tol = PSD_RTOL * max(1.0, max(diag))
        shift = tol * (1.0 - _CERT_MARGIN)
        if gershgorin_lower_bound(square, n) < -shift and not has_cholesky(square, n, shift):
            min_eig = min_eigenvalue(np.array(square).reshape(n, n))
            if not min_eig >= -tol:
                info = CovarianceInfo(
                    True, full, False,
                    f"not positive semi-definite (min eigenvalue {min_eig:.3g})")
    return square, info


def unpack_upper_triangle(values, n: int) -> tuple[np.ndarray | None, CovarianceInfo]:
    """Rebuild a symmetric (n, n) covariance from its row-major upper triangle.

    Plain floats up to the one array (see :func:`unpack_upper_triangle_square`).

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
    square, info = unpack_upper_triangle_square(values, n)
    return (None if square is None else readonly_array(square).reshape(n, n)), info


def pack_upper_triangle(cov: np.ndarray) -> list[float]:
    """Inverse of :func:`unpack_upper_triangle`: (n, n) -> list of n (n + 1) / 2 floats."""
    cov = np.asarray(cov, dtype=np.float64)
    if cov.ndim != 2 or cov.shape[0] != cov.shape[1]:
        raise ValueError(f"covariance must be square, got {cov.shape}")
    return cov[np.triu_indices(cov.shape[0])].tolist()
