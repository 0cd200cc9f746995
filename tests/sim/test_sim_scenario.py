"""Scenarios: bundled files load with the paper's numbers; bad input gives one clear message."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from repc_sim import reference
from repc_sim.errors import SimUserError
from repc_sim.scenario import bundled_names, load_scenario

EXPECTED = {
    "hover",
    "linear_noise",
    "vertical_circle_noise_low",
    "aggressive_linear",
    "fan_wind_circle",
    "crosswind_linear",
    "hexarotor_vo",
}


def test_all_bundled_scenarios_load():
    assert EXPECTED <= set(bundled_names())
    for name in bundled_names():
        scn = load_scenario(name)
        assert scn.name == name
        assert scn.constraints is not None and scn.mission is not None


def test_paper_numbers():
    lin = load_scenario("linear_noise")
    ref = lin.reference
    assert np.linalg.norm(np.subtract(ref.end_ned_m, ref.start_ned_m)) == pytest.approx(3.6)
    assert ref.laps == 5 and ref.peak_speed_m_s == 2.7
    (region,) = lin.sensors.noise_regions
    assert (region.coord, region.min_m, region.max_m, region.sigma_m) == ("y", -0.5, 0.5, 0.03)
    low = load_scenario("vertical_circle_noise_low").sensors.noise_regions[0]
    assert (low.coord, low.max_m, low.sigma_m) == ("altitude", 1.0, 0.03)
    assert load_scenario("aggressive_linear").reference.peak_speed_m_s == 3.6
    fan = load_scenario("fan_wind_circle")
    assert fan.reference.laps == 3 and fan.reference.speed_m_s == 2.0
    assert fan.constraints.vel_max_m_s[0] == 2.3 and fan.environment.wind.fan_ring.count == 8
    cw = load_scenario("crosswind_linear")
    path = np.subtract(cw.reference.end_ned_m, cw.reference.start_ned_m)
    wind = np.array(cw.environment.wind.constant_ned_m_s)
    assert np.linalg.norm(wind) == pytest.approx(6.0) and abs(wind @ path) < 1e-9
    hexa = load_scenario("hexarotor_vo")
    assert hexa.vehicle.mass_kg == 3.46 and hexa.sensors.source == "vo"
    assert load_scenario("hover").vehicle.mass_kg == 0.79


def test_reference_peak_speed_and_circle_speed():
    ref = load_scenario("linear_noise").reference
    ts = np.arange(0, reference.duration_s(ref), 0.005)
    speeds = [np.linalg.norm(reference.sample(ref, t)[1]) for t in ts]
    assert max(speeds) == pytest.approx(2.7, rel=1e-3)
    end = reference.sample(ref, reference.duration_s(ref))[0]
    assert np.allclose(end, ref.start_ned_m)  # 5 full laps end where they started
    circ = load_scenario("fan_wind_circle").reference
    for t in np.linspace(0, reference.duration_s(circ), 50):
        p, v, _ = reference.sample(circ, t)
        assert np.linalg.norm(v) == pytest.approx(2.0)
        assert np.linalg.norm(p - np.array(circ.center_ned_m)) == pytest.approx(1.5)
    assert reference.duration_s(circ) == pytest.approx(3 * 2 * math.pi * 1.5 / 2.0)


def _write(tmp_path, text):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("name: x\nvehicle: {preset: quadrotor_0p79kg, mass_kg: -1}\n", "vehicle.mass_kg = -1"),
        ("name: x\nvehicle: blimp\n", "vehicle.preset = 'blimp'"),
        (
            "name: x\nvehicle: quadrotor_0p79kg\nsensors: {source: lidar}\n",
            "sensors.source = 'lidar'",
        ),
        ("name: x\nvehicle: quadrotor_0p79kg\nwat: 1\n", "wat = 1"),
        (
            "name: x\nvehicle: quadrotor_0p79kg\nconstraints: {vel_max_m_s: [1, 2]}\n",
            "constraints.vel_max_m_s = [1, 2]",
        ),
        (
            "name: x\nvehicle: quadrotor_0p79kg\n"
            "sensors: {noise_regions: [{coord: y, sigma_m: 0}]}\n",
            "sensors.noise_regions.0.sigma_m = 0",
        ),
        ("name: [unclosed\n", "invalid YAML at line"),
        ("- just\n- a list\n", "must be a YAML mapping"),
    ],
)
def test_bad_scenario_names_field_and_value(tmp_path, text, needle):
    with pytest.raises(SimUserError) as err:
        load_scenario(_write(tmp_path, text))
    msg = str(err.value)
    assert needle in msg and "\n" not in msg


def test_unknown_scenario_name_lists_bundled():
    with pytest.raises(SimUserError, match=r"scenario = 'nosuch'.*linear_noise"):
        load_scenario("nosuch")


_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5),
    st.floats(allow_nan=True),
    st.text(max_size=5),
    st.lists(st.floats(-10, 10), max_size=4),
)
_keys = st.sampled_from(
    [
        "name",
        "vehicle",
        "sensors",
        "environment",
        "mission",
        "constraints",
        "autopilot",
        "telemetry",
        "initial",
        "duration_s",
        "junk",
    ]
)


@settings(max_examples=150, derandomize=True, deadline=None)
@given(
    st.dictionaries(
        _keys,
        st.one_of(_values, st.dictionaries(st.text(max_size=8), _values, max_size=3)),
        max_size=6,
    )
)
def test_arbitrary_documents_give_a_scenario_or_one_clear_error(doc):
    from repc_sim.scenario import parse_scenario

    try:
        parse_scenario(doc)
    except SimUserError as err:
        msg = str(err)
        assert (msg and "\n" not in msg and " = " in msg) or "mapping" in msg
