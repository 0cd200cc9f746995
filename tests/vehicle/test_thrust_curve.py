"""ThrustCurve: analytic values, inverse, validation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.vehicle import GRAVITY_M_S2, ThrustCurve


def test_linear_and_quadratic_analytic():
    """thr_mdl_fac is the autopilots' quadratic share (PX4 THR_MDL_FAC: thrust = (1 - f) PWM
    + f PWM^2; ArduPilot MOT_THST_EXPO): 0 linear, 1 quadratic."""
    lin = ThrustCurve(hover_throttle=0.5, mass_kg=1.0, thr_mdl_fac=0.0)
    assert lin.t_max_n == pytest.approx(2.0 * GRAVITY_M_S2)
    assert lin.throttle(GRAVITY_M_S2 / 2) == pytest.approx(0.25)
    quad = ThrustCurve(hover_throttle=0.5, mass_kg=1.0, thr_mdl_fac=1.0)
    assert quad.t_max_n == pytest.approx(4.0 * GRAVITY_M_S2)
    assert quad.thrust_n(0.25) == pytest.approx(GRAVITY_M_S2 / 4)
    assert quad.throttle(GRAVITY_M_S2) == pytest.approx(0.5)


def test_the_factor_is_the_quadratic_share_as_px4_defines_it():
    c = ThrustCurve(hover_throttle=0.6, mass_kg=0.79, thr_mdl_fac=0.3)
    s = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(c.thrust_n(s), c.t_max_n * (0.7 * s + 0.3 * s ** 2), rtol=1e-14)


def test_endpoints_and_clipping():
    c = ThrustCurve(hover_throttle=0.6, mass_kg=0.79, thr_mdl_fac=0.5)
    assert c.thrust_n(0.0) == 0.0 and c.thrust_n(1.0) == pytest.approx(c.t_max_n)
    assert c.throttle(0.0) == 0.0 and c.throttle(-5.0) == 0.0
    assert c.throttle(c.t_max_n * 3) == 1.0 and c.thrust_n(1.7) == pytest.approx(c.t_max_n)
    assert c.throttle(c.hover_thrust_n) == pytest.approx(0.6, abs=1e-14)
    arr = c.throttle(np.array([0.0, c.hover_thrust_n]))
    assert isinstance(arr, np.ndarray) and arr.shape == (2,)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(0.05, 0.95),
    st.floats(0.1, 20.0),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
)
def test_thrust_of_throttle_of_thrust_is_identity(hover, mass, a, frac):
    c = ThrustCurve(hover_throttle=hover, mass_kg=mass, thr_mdl_fac=a)
    t = frac * c.t_max_n
    assert c.thrust_n(c.throttle(t)) == pytest.approx(t, rel=1e-12, abs=1e-12 * c.t_max_n)
    assert c.throttle(c.thrust_n(frac)) == pytest.approx(frac, abs=1e-9)


def test_monotone():
    c = ThrustCurve(hover_throttle=0.55, mass_kg=3.46, thr_mdl_fac=0.2)
    s = np.linspace(0, 1, 101)
    assert np.all(np.diff(c.thrust_n(s)) > 0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"hover_throttle": 0.0, "mass_kg": 1.0}, "hover_throttle"),
        ({"hover_throttle": 1.0, "mass_kg": 1.0}, "hover_throttle"),
        ({"hover_throttle": math.nan, "mass_kg": 1.0}, "hover_throttle"),
        ({"hover_throttle": 0.5, "mass_kg": 0.0}, "mass_kg"),
        ({"hover_throttle": 0.5, "mass_kg": 1.0, "thr_mdl_fac": 1.2}, "thr_mdl_fac"),
        ({"hover_throttle": 0.5, "mass_kg": 1.0, "gravity_m_s2": -9.8}, "gravity_m_s2"),
        ({"hover_throttle": "0.5", "mass_kg": 1.0}, "hover_throttle"),
    ],
)
def test_bad_settings_fail_at_construction(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ThrustCurve(**kwargs)
