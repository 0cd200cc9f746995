"""The diagonal fast path of ``unpack_upper_triangle`` returns exactly what the general path
returns, for every input it accepts, and declines everything else."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link import covariance as cv

_floats = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
_any = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _general(values, n):
    saved = cv._diagonal_fast_path
    cv._diagonal_fast_path = lambda *a: None
    try:
        return cv.unpack_upper_triangle(values, n)
    finally:
        cv._diagonal_fast_path = saved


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
def test_fast_path_equals_general_path(n, diag, off):
    values = _triangle(n, diag, (lambda _k: math.nan) if off == "nan" else (lambda _k: 0.0))
    fast = cv._diagonal_fast_path(values, n, cv._indices(n)[2])
    assert fast is not None
    ref = _general(values, n)
    np.testing.assert_array_equal(fast[0], ref[0])
    assert fast[1] == ref[1]
    assert not fast[0].flags.writeable


@settings(max_examples=150, deadline=None, derandomize=True)
@given(n=st.sampled_from([3, 6]), diag=st.lists(_any, min_size=6, max_size=6),
       offs=st.lists(_any, min_size=15, max_size=15))
def test_fast_path_declines_or_agrees_on_arbitrary_input(n, diag, offs):
    values = _triangle(n, diag, lambda k: offs[k % len(offs)])
    fast = cv._diagonal_fast_path(values, n, cv._indices(n)[2])
    ref = _general(values, n)
    if fast is None:
        return
    np.testing.assert_array_equal(fast[0], ref[0])
    assert fast[1] == ref[1]


def test_fast_path_declines_unknown_and_negative():
    idx = cv._indices(6)[2]
    unknown = [math.nan] * 21
    assert cv._diagonal_fast_path(unknown, 6, idx) is None
    assert cv.unpack_upper_triangle(unknown, 6) == (None, cv.UNKNOWN_FIRST_NAN)
    neg = _triangle(6, [1, -1, 1, 1, 1, 1], lambda _k: math.nan)
    assert cv._diagonal_fast_path(neg, 6, idx) is None
    assert cv.unpack_upper_triangle(neg, 6)[1].reason.startswith("negative")
    wrong_length = [1.0] * 20
    assert cv._diagonal_fast_path(wrong_length, 6, idx) is None
