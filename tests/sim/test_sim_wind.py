"""Wind: fan-field values at and between fans, turbulence statistics, scenario fan ring."""

import math

import numpy as np
import pytest
from repc_sim.scenario import load_scenario
from repc_sim.wind import Fan, FanField, Turbulence, fan_ring
from repc_sim.world import build_wind


def _one_fan():
    return Fan(np.zeros(3), np.array([1.0, 0.0, 0.0]), 6.0, 0.4, 2.0, 0.15)


def test_fan_values_in_front_along_axis_and_behind():
    field = FanField([_one_fan()])
    assert field.velocity_ned_m_s(np.array([0.0, 0.0, 0.0])) == pytest.approx([6.0, 0.0, 0.0])
    # centre line decays as v0 / (1 + d / L)
    assert field.velocity_ned_m_s(np.array([2.0, 0.0, 0.0]))[0] == pytest.approx(3.0)
    # off axis by the jet half-width at d: factor exp(-1)
    w = 0.4 + 0.15 * 2.0
    assert field.velocity_ned_m_s(np.array([2.0, w, 0.0]))[0] == pytest.approx(3.0 * math.exp(-1))
    assert np.all(field.velocity_ned_m_s(np.array([-0.5, 0.0, 0.0])) == 0.0)


def test_fan_ring_in_front_of_each_fan_and_between_fans():
    fans = fan_ring(8, 3.0, np.array([0.0, 0.0, -1.0]), 10.0, 6.0, 0.4, 1.0, 0.08)
    field = FanField(fans)
    for f in fans:
        speed = np.linalg.norm(field.velocity_ned_m_s(f.pos_ned_m + 0.01 * f.axis_ned))
        assert 5.3 < speed < 6.5  # ~6 m/s right in front of each fan (paper sect. 3.2.4)
    # on the ring half-way between two neighbouring fans: far off both jets' axes
    mid = np.array([3.0 * math.cos(math.pi / 8), 3.0 * math.sin(math.pi / 8), -1.0])
    assert np.linalg.norm(field.velocity_ned_m_s(mid)) < 1.0
    # symmetric fans aimed straight at the centre cancel there
    sym = FanField(fan_ring(8, 3.0, np.array([0.0, 0.0, -1.0]), 0.0, 6.0, 0.4, 1.0, 0.08))
    assert np.linalg.norm(sym.velocity_ned_m_s(np.array([0.0, 0.0, -1.0]))) < 1e-9


def test_fan_wind_circle_scenario_varies_along_the_circle():
    scn = load_scenario("fan_wind_circle")
    wind = build_wind(scn, np.random.default_rng(0))
    ref = scn.reference
    speeds = []
    for th in np.linspace(0, 2 * math.pi, 73):
        p = np.array(ref.center_ned_m) + ref.radius_m * np.array([math.cos(th), math.sin(th), 0.0])
        speeds.append(np.linalg.norm(wind.fans.velocity_ned_m_s(p)))
    assert max(speeds) > 3.0 and min(speeds) < 1.0  # significant spatial variation


def test_turbulence_statistics_and_seed():
    sigma, tau = 0.8, 0.5
    a = Turbulence(sigma, tau, np.random.default_rng(7))
    samples = np.array([a.step(0.01).copy() for _ in range(60000)])
    assert np.std(samples) == pytest.approx(sigma, rel=0.1)
    lag = round(tau / 0.01)
    x = samples[:, 0] - samples[:, 0].mean()
    rho = float(x[:-lag] @ x[lag:] / (x @ x))
    assert rho == pytest.approx(math.exp(-1), abs=0.08)
    b = Turbulence(sigma, tau, np.random.default_rng(7))
    assert np.array_equal(np.array([b.step(0.01).copy() for _ in range(100)]), samples[:100])
