"""Speed profiles against their closed forms."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.mission.profile import RampProfile, TrapezoidProfile, time_at_distance


def test_trapezoid_closed_form():
    p = TrapezoidProfile(3.6, 2.7, 3.0)
    ta = 2.7 / 3.0
    assert p.actual_peak_speed_m_s == 2.7
    assert p.duration_s == pytest.approx(2 * ta + (3.6 - 2.7**2 / 3.0) / 2.7)
    s, v = p.evaluate(np.array([0.0, ta / 2, ta, p.duration_s / 2, p.duration_s, 99.0]))
    np.testing.assert_allclose(s[:3], [0.0, 0.5 * 3.0 * (ta / 2) ** 2, 0.5 * 2.7 * ta])
    np.testing.assert_allclose(s[3:], [1.8, 3.6, 3.6])
    np.testing.assert_allclose(v, [0.0, 1.35, 2.7, 2.7, 0.0, 0.0], atol=1e-12)


def test_trapezoid_becomes_triangular_on_short_distance():
    p = TrapezoidProfile(1.0, 10.0, 4.0)
    assert p.actual_peak_speed_m_s == pytest.approx(2.0)  # sqrt(1 * 4)
    assert p.cruise_time_s == 0.0
    assert p.duration_s == pytest.approx(1.0)
    s, v = p.evaluate(np.array([0.5, 1.0]))
    np.testing.assert_allclose([s[0], v[0], s[1], v[1]], [0.5, 2.0, 1.0, 0.0], atol=1e-12)


def test_ramp_closed_form():
    p = RampProfile(10.0, 2.0, 1.0)
    assert p.ramp_distance_m == 1.0
    assert p.duration_s == pytest.approx(2.0 + 8.0 / 2.0)
    s, v = p.evaluate(np.array([0.5, 1.0, 3.0, 5.5, 6.0]))
    np.testing.assert_allclose(v, [1.0, 2.0, 2.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s, [2.0 * (0.125 - 0.03125), 1.0, 5.0, 10.0 - 0.1875, 10.0])


@settings(max_examples=60, deadline=None)
@given(st.floats(0.05, 20.0), st.floats(0.1, 6.0), st.floats(0.2, 10.0), st.floats(0.0, 1.0))
def test_profiles_consistent_and_bounded(distance, speed, accel, frac):
    ramp_s = max(frac * distance / speed, 1e-3)
    for p, bound in (
        (TrapezoidProfile(distance, speed, accel), speed),
        (RampProfile(distance, speed, ramp_s), speed),
    ):
        t = np.linspace(-0.1, p.duration_s + 0.1, 2001)
        s, v = p.evaluate(t)
        assert np.all(v <= bound + 1e-12) and np.all(v >= 0.0)
        assert np.all(np.diff(s) >= -1e-12)
        assert s[0] == 0.0 and s[-1] == pytest.approx(distance, abs=1e-9)
        h = 1e-6
        fd = (p.evaluate(t + h)[0] - p.evaluate(t - h)[0]) / (2 * h)
        np.testing.assert_allclose(fd, v, atol=1e-4 * (1.0 + accel + speed / ramp_s))
        back = time_at_distance(p, np.array([0.0, 0.5 * distance]))
        assert back[0] == 0.0
        assert p.evaluate(back[1:])[0][0] == pytest.approx(0.5 * distance, abs=1e-9)
        assert math.isfinite(p.duration_s)
