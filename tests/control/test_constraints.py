"""Polytope (constraints.py): construction checks, box recognition, pairs."""

from __future__ import annotations

import numpy as np
import pytest

from repc_companion.control.constraints import Polytope


def test_box_rows_names_and_bounds():
    p = Polytope.box(3, {0: (-1.0, 2.0), 2: (-np.inf, 0.5)}, labels=["a", "b", "c"])
    np.testing.assert_array_equal(p.G, [[1, 0, 0], [-1, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(p.g, [2.0, 1.0, 0.5])
    assert p.names == ("a<=", "a>=", "c<=") and p.is_box()
    lo, hi = p.box_bounds()
    np.testing.assert_array_equal(lo, [-1.0, -np.inf, -np.inf])
    np.testing.assert_array_equal(hi, [2.0, np.inf, 0.5])
    assert p.contains(np.array([0.0, 100.0, 0.0])) and not p.contains(np.array([3.0, 0, 0]))
    up, cu, lo_rows, cl = p.box_pairs()
    assert list(up) == [0] and list(lo_rows) == [1] and cu[0] == 1.0 and cl[0] == -1.0


def test_scaled_box_rows():
    """2 z <= 4 and -3 z <= 3 are the box -1 <= z <= 2."""
    p = Polytope(np.array([[2.0], [-3.0]]), np.array([4.0, 3.0]))
    lo, hi = p.box_bounds()
    assert lo[0] == -1.0 and hi[0] == 2.0


def test_general_rows_are_not_a_box():
    p = Polytope(np.array([[1.0, 1.0], [1.0, 0.0]]), np.array([1.0, 1.0]))
    assert not p.is_box() and p.box_bounds() is None and p.box_pairs() is None


@pytest.mark.parametrize("G,g,names,match", [
    (np.ones((2, 2)), np.ones(3), (), "rows"),
    (np.array([[np.nan, 1.0]]), np.ones(1), (), "finite"),
    (np.ones((1, 2)), np.array([np.nan]), (), "NaN"),
    (np.ones((2, 2)), np.ones(2), ("a",), "names"),
])
def test_bad_polytopes(G, g, names, match):
    with pytest.raises(ValueError, match=match):
        Polytope(G, g, names)


def test_bad_box():
    with pytest.raises(ValueError, match="lower"):
        Polytope.box(2, {0: (1.0, -1.0)})
    with pytest.raises(ValueError, match="outside"):
        Polytope.box(2, {2: (-1.0, 1.0)})


def test_empty_polytope():
    p = Polytope.empty(3)
    assert p.rows == 0 and p.dim == 3 and p.is_box()
    lo, hi = p.box_bounds()
    assert np.all(np.isinf(lo)) and np.all(np.isinf(hi))
    assert p.contains(np.full(3, 1e9))
