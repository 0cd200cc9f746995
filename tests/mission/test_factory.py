"""Missions from plain dicts: round trips and bad-input messages."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings

from repc_companion.mission import (
    Circle,
    Hover,
    Leg,
    Sequence,
    SettingError,
    WaypointLaps,
    mission_from_dict,
    mission_to_dict,
)

from ._strategies import any_mission

LAPS = {
    "type": "waypoint_laps",
    "a_ned_m": [0.0, 0.0, -1.5],
    "b_ned_m": [3.6, 0.0, -1.5],
    "laps": 5,
    "peak_speed_m_s": 2.7,
    "accel_m_s2": 3.0,
}


@settings(max_examples=60, deadline=None)
@given(any_mission)
def test_round_trip(mission):
    d = mission_to_dict(mission)
    again = mission_from_dict(d)
    assert again == mission
    assert mission_to_dict(again) == d
    t = np.linspace(-1.0, mission.duration_s + 1.0, 50)
    np.testing.assert_array_equal(again.reference(t), mission.reference(t))


def test_yaml_like_dict_builds_the_paper_mission():
    m = mission_from_dict(LAPS)
    assert m == WaypointLaps((0, 0, -1.5), (3.6, 0, -1.5), 5, 2.7, 3.0)
    assert mission_to_dict(m) == {**LAPS, "dwell_s": 0.0, "heading_rad": 0.0}


def test_sequence_with_takeoff_to_next_start():
    d = {
        "type": "sequence",
        "segments": [
            {"type": "takeoff", "climb_speed_m_s": 0.5, "from_ned_m": [0, 1, 0]},
            {"type": "hover", "pos_ned_m": [0, 1, -2], "duration_s": 2},
            {"type": "circle", "center_ned_m": [0, 0, -2], "radius_m": 1, "speed_m_s": 1,
             "laps": 2, "plane": "vertical"},
        ],
    }  # fmt: skip
    m = mission_from_dict(d)
    assert isinstance(m, Sequence)
    assert [type(s) for s in m.segments] == [Leg, Hover, Circle]
    assert m.segments[0].to_ned_m == (0.0, 1.0, -2.0)
    assert m.n_laps == 2 and m.lap_index(0.0) == -1


CIRCLE = {"type": "circle", "center_ned_m": [0, 0, -2], "radius_m": 1, "speed_m_s": 1, "laps": 1}
EIGHT = {"type": "figure_eight", "center_ned_m": [0, 0, -2], "size_m": 4, "speed_m_s": 1, "laps": 1}
HOVER = {"type": "hover", "pos_ned_m": [0, 0, -1], "duration_s": 1}


@pytest.mark.parametrize(
    ("d", "message"),
    [
        ({**LAPS, "peak_speed_m_s": -1}, "mission.peak_speed_m_s: must be > 0, got -1"),
        ({**LAPS, "laps": 2.5}, "mission.laps: must be an integer >= 1, got 2.5"),
        ({**LAPS, "laps": True}, "mission.laps: must be an integer >= 1, got True"),
        ({**LAPS, "dwell_s": -0.1}, "mission.dwell_s: must be >= 0, got -0.1"),
        ({**LAPS, "accel_m_s2": float("nan")}, "mission.accel_m_s2: must be a finite number"),
        ({**LAPS, "a_ned_m": [0, 0]}, "mission.a_ned_m: must be 3 finite numbers"),
        ({**LAPS, "a_ned_m": "north"}, "mission.a_ned_m: must be 3 finite numbers"),
        ({**LAPS, "b_ned_m": [0, 0, -1.5]}, "mission.b_ned_m: must differ from a_ned_m"),
        ({**LAPS, "speed": 3}, "mission.speed: unknown field for type 'waypoint_laps'"),
        ({k: v for k, v in LAPS.items() if k != "laps"}, "mission.laps: missing (required"),
        ({"type": "spiral"}, "mission.type: must be one of ['hover', "),
        ({"a_ned_m": [0, 0, 0]}, "mission.type: must be one of"),
        (
            {**CIRCLE, "plane": "diagonal"},
            "mission.plane: must be one of ['horizontal', 'vertical'], got 'diagonal'",
        ),
        ({**CIRCLE, "radius_m": 0.1, "speed_m_s": 2}, "mission.ramp_s: the two ramps"),
        ({**EIGHT, "size_m": -4}, "mission.size_m: must be > 0, got -4"),
        ({**HOVER, "duration_s": 0}, "mission.duration_s: must be > 0, got 0"),
        ({"type": "takeoff", "climb_speed_m_s": 1}, "mission.to_ned_m: missing"),
        (
            {"type": "takeoff", "to_ned_m": [0, 0, 1], "climb_speed_m_s": 1},
            "mission.to_ned_m: must be above from_ned_m [0.0, 0.0, 0.0] (smaller z), "
            "got [0.0, 0.0, 1.0]",
        ),
        (
            {"type": "takeoff", "to_ned_m": [0, 0, -1], "climb_speed_m_s": 0},
            "mission.climb_speed_m_s: must be > 0, got 0",
        ),
        ({"type": "sequence", "segments": []}, "mission.segments: must be a non-empty list"),
        (
            {"type": "sequence", "segments": [LAPS, {**LAPS, "peak_speed_m_s": 0}]},
            "mission.segments[1].peak_speed_m_s: must be > 0, got 0",
        ),
        (
            {"type": "sequence", "segments": [LAPS, "hover"]},
            "mission.segments[1]: must be a mapping with a 'type', got 'hover'",
        ),
        (
            {"type": "sequence", "segments": [HOVER, LAPS]},
            "mission.segments[1]: must start where segments[0] ends [0.0, 0.0, -1.0] (gap 0.5 m)",
        ),
    ],
)
def test_bad_input_names_field_and_value(d, message):
    with pytest.raises(ValueError, match="^" + re.escape(message)) as info:
        mission_from_dict(d)
    assert isinstance(info.value, SettingError)


def test_not_a_mapping():
    with pytest.raises(ValueError, match="^" + re.escape("mission: must be a mapping")):
        mission_from_dict([1, 2])  # type: ignore[arg-type]


def test_direct_construction_names_the_class():
    with pytest.raises(ValueError, match="^" + re.escape("Circle.radius_m: must be > 0, got 0")):
        Circle((0, 0, -1), 0, 1.0, 1)
    message = "Sequence.segments[0]: must be a mission"
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        Sequence((LAPS,))  # type: ignore[arg-type]
