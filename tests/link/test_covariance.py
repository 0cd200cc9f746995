import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link.covariance import pack_upper_triangle, unpack_upper_triangle

NAN = math.nan


def _diag_only(diag):
    n = len(diag)
    cov = np.full((n, n), NAN)
    np.fill_diagonal(cov, diag)
    return pack_upper_triangle(cov)


def test_upper_triangle_is_row_major():
    # 3x3: (0,0) (0,1) (0,2) (1,1) (1,2) (2,2)
    cov, info = unpack_upper_triangle([1, 0.1, 0.2, 2, 0.3, 3], 3)
    assert info.known and info.full and info.psd and info.reason == ""
    np.testing.assert_array_equal(cov, [[1, 0.1, 0.2], [0.1, 2, 0.3], [0.2, 0.3, 3]])


def test_px4_diagonal_only_gives_zero_off_diagonals_not_full():
    cov, info = unpack_upper_triangle(_diag_only([1, 2, 3, 4, 5, 6]), 6)
    assert info.known and not info.full and info.psd and info.usable
    np.testing.assert_array_equal(cov, np.diag([1, 2, 3, 4, 5, 6.0]))


def test_first_element_nan_means_unknown():
    tri = [NAN] + [0.0] * 20
    cov, info = unpack_upper_triangle(tri, 6)
    assert cov is None and not info.known and "first element" in info.reason


def test_nan_on_later_diagonal_is_unknown_with_reason():
    cov, info = unpack_upper_triangle(_diag_only([1, 2, NAN, 4, 5, 6]), 6)
    assert cov is None and not info.usable and "diagonal" in info.reason


def test_negative_variance_is_refused():
    cov, info = unpack_upper_triangle(_diag_only([1, -2, 3, 4, 5, 6]), 6)
    assert cov is None and "negative" in info.reason


def test_non_psd_is_flagged_but_kept():
    cov, info = unpack_upper_triangle([1, 5, 1], 2)  # [[1,5],[5,1]] has eigenvalue -4
    assert info.known and not info.psd and not info.usable and "semi-definite" in info.reason
    assert cov.shape == (2, 2) and not cov.flags.writeable


def test_wrong_length_raises():
    with pytest.raises(ValueError):
        unpack_upper_triangle([1.0] * 20, 6)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3, 3, allow_nan=False), min_size=36, max_size=36))
def test_random_psd_round_trip(vals):
    a = np.array(vals).reshape(6, 6)
    cov = a @ a.T + 1e-3 * np.eye(6)
    back, info = unpack_upper_triangle(pack_upper_triangle(cov), 6)
    assert info.usable and info.full
    np.testing.assert_allclose(back, cov)
