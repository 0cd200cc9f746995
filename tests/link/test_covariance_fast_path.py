"""The plain-float ``unpack_upper_triangle`` returns exactly what the original numpy algorithm
(kept here as the oracle) returns: same matrix bits, same interpretation, for every input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link import covariance as cv

_floats = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
_any = st.floats(allow_nan=True, allow_infinity=True, width=64)
_f32 = st.floats(allow_nan=True, allow_infinity=True, width=32)


def _reference(values, n):
    """The numpy implementation this module had before the plain-float one."""
    rows, cols = np.triu_indices(n)
    dpos = np.flatnonzero(rows == cols)
    tri = np.array(values, dtype=np.float64)
    if tri.shape != rows.shape:
        raise ValueError(f"expected {rows.size} covariance floats, got {tri.shape}")
    if tri[0] != tri[0]:
        return None, cv.UNKNOWN_FIRST_NAN
    diag = tri[dpos]
    if not np.isfinite(diag).all():
        return None, cv.CovarianceInfo(False, False, False, "non-finite value on the diagonal")
    if (diag < 0.0).any():
        return None, cv.CovarianceInfo(False, False, False, "negative variance on the diagonal")
    bad = ~np.isfinite(tri)
    full = not bad.any()
    tri[bad] = 0.0
    cov = np.empty((n, n))
    cov[rows, cols] = tri
    cov[cols, rows] = tri
    tri[dpos] = 0.0
    if not tri.any():
        psd, reason = True, ""
    else:
        scale = max(1.0, float(diag.max()))
        min_eig = float(np.linalg.eigvalsh(cov)[0])
        psd = min_eig >= -cv.PSD_RTOL * scale
        reason = "" if psd else f"not positive semi-definite (min eigenvalue {min_eig:.3g})"
    return cov, cv.CovarianceInfo(True, full, psd, reason)


def _same(values, n):
    got = cv.unpack_upper_triangle(values, n)
    ref = _reference(values, n)
    assert got[1] == ref[1]
    if ref[0] is None:
        assert got[0] is None
    else:
        assert got[0].shape == (n, n) and got[0].dtype == np.float64
        assert not got[0].flags.writeable
        np.testing.assert_array_equal(got[0], ref[0])
        assert got[0].tobytes() == ref[0].tobytes()  # -0.0 kept as the reference keeps it


def _triangle(n, diag, off_value):
    out = []
    k = 0
    for i in range(n):
        for j in range(i, n):
            out.append(diag[i] if i == j else off_value(k))
            k += 1
    return out


@settings(max_examples=150, deadline=None, derandomize=True)
@given(n=st.sampled_from([1, 3, 6, 9]), diag=st.lists(_floats, min_size=9, max_size=9),
       off=st.sampled_from(["nan", "zero"]))
def test_diagonal_inputs_equal_the_reference(n, diag, off):
    values = _triangle(n, diag, (lambda _k: math.nan) if off == "nan" else (lambda _k: 0.0))
    _same(values, n)
    _cov, info = cv.unpack_upper_triangle(values, n)
    assert info.usable and info.full == (off == "zero" or n == 1)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(n=st.sampled_from([3, 6]), diag=st.lists(_any, min_size=6, max_size=6),
       offs=st.lists(_any, min_size=15, max_size=15))
def test_arbitrary_input_equals_the_reference(n, diag, offs):
    _same(_triangle(n, diag, lambda k: offs[k % len(offs)]), n)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(n=st.sampled_from([6, 9]), seed=st.integers(0, 2**32 - 1),
       kind=st.sampled_from(["psd", "indefinite", "nan_off", "float32"]))
def test_dense_matrices_equal_the_reference(n, seed, kind):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    c = a @ a.T * 0.01 if kind != "indefinite" else a + a.T
    if kind == "nan_off":
        c[0, n - 1] = c[n - 1, 0] = math.nan
    values = c[np.triu_indices(n)].tolist()
    if kind == "float32":  # what arrives on the wire
        values = np.asarray(values, dtype=np.float32).astype(np.float64).tolist()
    _same(values, n)
    _same(tuple(values), n)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(values=st.lists(_f32, min_size=21, max_size=21))
def test_wire_floats_equal_the_reference(values):
    _same(values, 6)


def test_length_and_array_inputs():
    with pytest.raises(ValueError, match="expected 21 covariance floats, got \\(20,\\)"):
        cv.unpack_upper_triangle([0.0] * 20, 6)
    with pytest.raises(ValueError, match="expected 21 covariance floats"):
        cv.unpack_upper_triangle(np.zeros((3, 7)), 6)
    values = np.eye(6)[np.triu_indices(6)]
    _same(values, 6)


def test_min_eigenvalue_equals_numpy():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.normal(size=(6, 6))
        c = a + a.T
        assert cv.min_eigenvalue(c) == float(np.linalg.eigvalsh(c)[0])
