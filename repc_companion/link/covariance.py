"""NaN-aware unpacking of MAVLink upper-triangle covariances (pure).

MAVLink sends a symmetric n x n covariance as its upper triangle, row-major
(``n (n + 1) / 2`` floats: (0,0), (0,1) .. (0,n-1), (1,1), (1,2) ..). Conventions handled:

* first element NaN: covariance unknown (MAVLink's documented marker) -> ``None``;
* NaN (or inf, or negative) on the diagonal: unusable -> ``None`` with a reason;
* NaN off-diagonals (PX4 fills only the diagonal): set to 0, ``full = False``;
* not positive semi-definite (after the above): matrix kept, ``psd = False`` with a reason.
"""

from __future__ import annotations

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


@dataclass(frozen=True, slots=True)
class _Layout:
    """Positions in the n (n + 1) / 2 triangle: of the diagonal, of the off-diagonals, and of
    each element of the row-major n x n matrix."""

    length: int
    diagonal: tuple[int, ...]
    off_diagonal: tuple[int, ...]
    square: tuple[int, ...]


_LAYOUTS: dict[int, _Layout] = {}


def _layout(n: int) -> _Layout:
    lay = _LAYOUTS.get(n)
    if lay is None:
        tri = [(i, j) for i in range(n) for j in range(i, n)]
        index = {ij: k for k, ij in enumerate(tri)}
        square = tuple(index[min(i, j), max(i, j)] for i in range(n) for j in range(n))
        diagonal = tuple(index[i, i] for i in range(n))
        off = tuple(k for k in range(len(tri)) if k not in diagonal)
        lay = _LAYOUTS[n] = _Layout(len(tri), diagonal, off, square)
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


def _floats(values, length: int) -> list[float]:
    if type(values) not in (list, tuple):
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (length,):
            raise ValueError(f"expected {length} covariance floats, got {values.shape}")
        return values.tolist()
    if len(values) != length:
        raise ValueError(f"expected {length} covariance floats, got {(len(values),)}")
    return [float(v) for v in values]


def unpack_upper_triangle(values, n: int) -> tuple[np.ndarray | None, CovarianceInfo]:
    """Rebuild a symmetric (n, n) covariance from its row-major upper triangle.

    Plain floats up to one array (and one eigenvalue call when an off-diagonal is non-zero).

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
    lay = _layout(n)
    tri = _floats(values, lay.length)
    if tri[0] != tri[0]:  # NaN
        return None, UNKNOWN_FIRST_NAN
    diag = [tri[k] for k in lay.diagonal]
    for v in diag:
        if v - v != 0.0:  # NaN or inf
            return None, NON_FINITE_DIAGONAL
    for v in diag:
        if v < 0.0:
            return None, NEGATIVE_DIAGONAL
    full = True
    coupled = False  # some off-diagonal is non-zero
    for k in lay.off_diagonal:
        v = tri[k]
        if v - v != 0.0:
            tri[k] = 0.0
            full = False
        elif v != 0.0:
            coupled = True
    cov = np.array([tri[k] for k in lay.square]).reshape(n, n)
    info = KNOWN_FULL if full else KNOWN_PARTIAL
    if coupled:  # a diagonal matrix with a non-negative diagonal is PSD: no eigenvalues
        min_eig = min_eigenvalue(cov)
        if not min_eig >= -PSD_RTOL * max(1.0, max(diag)):
            info = CovarianceInfo(True, full, False,
                                  f"not positive semi-definite (min eigenvalue {min_eig:.3g})")
    cov.setflags(write=False)
    return cov, info


def pack_upper_triangle(cov: np.ndarray) -> list[float]:
    """Inverse of :func:`unpack_upper_triangle`: (n, n) -> list of n (n + 1) / 2 floats."""
    cov = np.asarray(cov, dtype=np.float64)
    if cov.ndim != 2 or cov.shape[0] != cov.shape[1]:
        raise ValueError(f"covariance must be square, got {cov.shape}")
    return cov[np.triu_indices(cov.shape[0])].tolist()
