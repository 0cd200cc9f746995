"""Every mission type: consistency (v = dp/dt), bounds, joins, laps, horizon, re-anchoring."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.mission import (
    Circle,
    FigureEight,
    Hover,
    Leg,
    Sequence,
    WaypointLaps,
    takeoff,
    with_takeoff,
)

from ._strategies import any_mission, peak_speed

PAPER_LAPS = WaypointLaps((0.0, 0.0, -1.5), (3.6, 0.0, -1.5), 5, 2.7, 3.0)


def _times(mission, n=1500):
    return np.linspace(-0.5, mission.duration_s + 0.5, n)


# -- properties over every type ---------------------------------------------------------------
@settings(max_examples=80, deadline=None)
@given(any_mission)
def test_velocity_is_derivative_of_position(mission):
    t = _times(mission, 800)
    h = 1e-6
    fd = (mission.reference(t + h)[:, :3] - mission.reference(t - h)[:, :3]) / (2 * h)
    # Central differences are exact to O(h * jump in acceleration) at trapezoid corners.
    np.testing.assert_allclose(fd, mission.reference(t)[:, 3:], atol=2e-5)


@settings(max_examples=80, deadline=None)
@given(any_mission)
def test_speed_never_exceeds_configured_peak(mission):
    speed = np.linalg.norm(mission.reference(_times(mission, 4000))[:, 3:], axis=1)
    assert np.all(speed <= peak_speed(mission) + 1e-9)


@settings(max_examples=60, deadline=None)
@given(any_mission)
def test_rest_before_start_and_after_end(mission):
    before = mission.reference(np.array([-10.0, -1e-3, 0.0]))
    after = mission.reference(np.array([mission.duration_s, mission.duration_s + 1e-3, 1e6]))
    np.testing.assert_allclose(before[:, :3], np.tile(mission.start_ned_m, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(after[:, :3], np.tile(mission.end_ned_m, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(before[:, 3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(after[:, 3:], 0.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(any_mission, st.floats(-1.0, 30.0), st.floats(0.001, 0.2), st.integers(1, 40))
def test_horizon_matches_pointwise_reference(mission, t0, dt, n):
    hor = mission.horizon(t0, dt, n)
    assert hor.shape == (n, 6)
    for k in (0, n // 2, n - 1):
        np.testing.assert_allclose(hor[k], mission.reference(t0 + (k + 1) * dt), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(any_mission)
def test_lap_index_monotonic_and_complete(mission):
    idx = mission.lap_index(_times(mission, 3000))
    assert np.all(np.diff(idx) >= 0)
    assert idx[-1] == mission.n_laps - 1
    assert set(np.unique(idx[idx >= 0])) == set(range(mission.n_laps))
    for k, t_k in enumerate(mission.lap_starts_s):
        assert mission.lap_index(float(t_k)) == k


@settings(max_examples=40, deadline=None)
@given(any_mission, st.tuples(*[st.floats(-10.0, 10.0)] * 3))
def test_shifted_translates_positions_only(mission, offset):
    moved = mission.shifted(offset)
    assert type(moved) is type(mission)
    assert moved.duration_s == pytest.approx(mission.duration_s)
    t = _times(mission, 200)
    delta = moved.reference(t) - mission.reference(t)
    np.testing.assert_allclose(delta[:, :3], np.tile(offset, (t.size, 1)), atol=1e-9)
    np.testing.assert_allclose(delta[:, 3:], 0.0, atol=1e-9)
    np.testing.assert_array_equal(moved.lap_index(t), mission.lap_index(t))


def test_scalar_and_array_shapes():
    assert PAPER_LAPS.reference(1.0).shape == (6,)
    assert PAPER_LAPS.reference(np.array([1.0, 2.0])).shape == (2, 6)
    assert isinstance(PAPER_LAPS.lap_index(5.0), int)
    assert PAPER_LAPS.yaw_rad(1.0) == 0.0
    assert PAPER_LAPS.yaw_rad(np.zeros(4)).shape == (4,)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((float("nan"), 0.01, 25), "horizon.t0_s: must be finite, got nan"),
        ((0.0, 0.0, 25), "horizon.dt_s: must be a finite number > 0, got 0.0"),
        ((0.0, 0.01, 0), "horizon.n: must be an integer >= 1, got 0"),
    ],
)
def test_horizon_rejects_bad_arguments(args, message):
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        PAPER_LAPS.horizon(*args)


# -- analytic references per type -------------------------------------------------------------
def test_hover_is_constant():
    h = Hover((1.0, 2.0, -3.0), 4.0, heading_rad=0.5)
    np.testing.assert_array_equal(h.reference(np.linspace(-1, 5, 7)), [[1, 2, -3, 0, 0, 0]] * 7)
    assert h.n_laps == 0 and h.lap_index(2.0) == -1 and h.yaw_rad(2.0) == 0.5


def test_waypoint_laps_paper_case():
    m, leg = PAPER_LAPS, PAPER_LAPS.leg_duration_s
    ta = 2.7 / 3.0
    assert leg == pytest.approx(2 * ta + (3.6 - 2.7**2 / 3.0) / 2.7)
    assert m.duration_s == pytest.approx(10 * leg)
    assert m.actual_peak_speed_m_s == 2.7
    np.testing.assert_allclose(m.reference(leg), [3.6, 0, -1.5, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(m.reference(0.5 * leg), [1.8, 0, -1.5, 2.7, 0, 0], atol=1e-12)
    np.testing.assert_allclose(m.reference(1.5 * leg), [1.8, 0, -1.5, -2.7, 0, 0], atol=1e-12)
    # A lap is A -> B -> A: every lap starts at A at rest.
    np.testing.assert_allclose(m.lap_starts_s, 2 * leg * np.arange(5))
    for t_k in m.lap_starts_s:
        np.testing.assert_allclose(m.reference(t_k), [0, 0, -1.5, 0, 0, 0], atol=1e-12)
    assert m.lap_index(m.duration_s - 1e-6) == 4


def test_waypoint_laps_short_legs_are_triangular():
    m = WaypointLaps((0, 0, -1), (0, 1.0, -1), 2, 3.6, 2.0)
    assert m.actual_peak_speed_m_s == pytest.approx(math.sqrt(2.0))
    assert m.leg_duration_s == pytest.approx(2 * math.sqrt(2.0) / 2.0)
    speed = np.linalg.norm(m.reference(np.linspace(0, m.duration_s, 5001))[:, 3:], axis=1)
    assert speed.max() == pytest.approx(math.sqrt(2.0), rel=1e-3)


def test_waypoint_laps_dwell():
    m = WaypointLaps((0, 0, -1), (2, 0, -1), 2, 1.0, 1.0, dwell_s=0.7)
    leg = m.leg_duration_s
    assert m.duration_s == pytest.approx(4 * leg + 3 * 0.7)
    np.testing.assert_allclose(m.reference(leg + 0.35), [2, 0, -1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(m.lap_starts_s, [0.0, 2 * (leg + 0.7)])


def test_leg_and_takeoff():
    climb = takeoff((1.0, 2.0, -2.0), 0.5, accel_m_s2=0.25)
    assert climb.from_ned_m == (1.0, 2.0, 0.0)
    assert climb.duration_s == pytest.approx(2 * 2.0 + (2.0 - 0.25 / 0.25) / 0.5)
    np.testing.assert_allclose(climb.reference(climb.duration_s / 2), [1, 2, -1, 0, 0, -0.5])
    assert isinstance(climb, Leg) and climb.n_laps == 0


@pytest.mark.parametrize("plane", ["horizontal", "vertical"])
def test_circle_geometry_and_timing(plane):
    c = Circle((1.0, -1.0, -2.0), 1.5, 2.0, 3, plane, ramp_s=1.2)
    arc = 3 * 2 * math.pi * 1.5
    assert c.duration_s == pytest.approx(2 * 1.2 + (arc - 2.0 * 1.2) / 2.0)
    t = np.linspace(0, c.duration_s, 3001)
    x = c.reference(t)
    rel = x[:, :3] - np.array(c.center_ned_m)
    normal = 2 if plane == "horizontal" else 0
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), 1.5, atol=1e-12)
    np.testing.assert_allclose(rel[:, normal], 0.0, atol=1e-12)
    np.testing.assert_allclose(x[:, 3 + normal], 0.0, atol=1e-12)
    cruise = (t > 1.2) & (t < c.duration_s - 1.2)
    np.testing.assert_allclose(np.linalg.norm(x[cruise, 3:], axis=1), 2.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ij,ij->i", rel, x[:, 3:]), 0.0, atol=1e-9)  # tangent
    np.testing.assert_allclose(np.linalg.norm(c.reference(0.6)[3:]), 1.0, atol=1e-12)  # v/2
    assert c.centripetal_accel_m_s2 == pytest.approx(4.0 / 1.5)


def test_vertical_circle_reaches_below_one_meter():
    c = Circle((0.0, 0.0, -1.6), 1.0, 1.5, 2, "vertical", 1.0)
    assert c.min_height_m == pytest.approx(0.6)
    z = c.reference(np.linspace(0, c.duration_s, 5001))[:, 2]
    assert -z.max() == pytest.approx(0.6, abs=1e-5)
    assert Circle((0, 0, -1.6), 1.0, 1.5, 2).min_height_m == pytest.approx(1.6)


def test_circle_lap_starts_at_start_point():
    c = Circle((0, 0, -2), 1.0, 3.0, 3, ramp_s=1.0)
    cruise_lap_s = 2 * math.pi / 3.0
    # The ramp (half the speed on average over ramp_s) lengthens the first lap by ramp_s / 2.
    np.testing.assert_allclose(np.diff(c.lap_starts_s), [cruise_lap_s + 0.5, cruise_lap_s])
    for t_k in c.lap_starts_s:
        np.testing.assert_allclose(c.reference(t_k)[:3], c.start_ned_m, atol=1e-9)
    # Ramp covering more than one lap: ramp distance 3 * 3 / 2 = 4.5 m > 2 pi 0.5 = 3.14 m.
    long_ramp = Circle((0, 0, -2), 0.5, 3.0, 4, ramp_s=3.0)
    assert long_ramp.lap_index(3.0) == 1
    for t_k in long_ramp.lap_starts_s:
        np.testing.assert_allclose(long_ramp.reference(t_k)[:3], long_ramp.start_ned_m, atol=1e-8)


def test_figure_eight_on_lemniscate_at_constant_speed():
    f = FigureEight((2.0, 1.0, -1.5), 4.0, 2.0, 2, ramp_s=1.0)
    a = 2.0
    t = np.linspace(0, f.duration_s, 4001)
    x = f.reference(t)
    n, e = x[:, 0] - 2.0, x[:, 1] - 1.0
    np.testing.assert_allclose(n**4 - a**2 * n**2 + a**2 * e**2, 0.0, atol=1e-9)  # Gerono
    np.testing.assert_allclose(x[:, 2], -1.5)
    cruise = (t > 1.0) & (t < f.duration_s - 1.0)
    np.testing.assert_allclose(np.linalg.norm(x[cruise, 3:], axis=1), 2.0, atol=1e-12)
    assert np.ptp(n) == pytest.approx(4.0, abs=1e-4)
    assert np.ptp(e) == pytest.approx(a, abs=1e-4)  # width = size / 2
    # Independent lap length: a fine polyline along the angle parameterization.
    th = np.linspace(0, 2 * np.pi, 400001)
    poly = np.sum(np.hypot(np.diff(a * np.sin(th)), np.diff(a * np.sin(th) * np.cos(th))))
    assert f.lap_length_m == pytest.approx(poly, rel=1e-9)
    assert f.duration_s == pytest.approx(2.0 + (2 * poly - 2.0) / 2.0, rel=1e-9)


def test_sequence_joins_are_continuous():
    main = Circle((0, 0, -2), 1.0, 2.0, 2, "vertical", 1.0)
    seq = with_takeoff(main, 0.8, hover_s=1.5)
    assert [type(s) for s in seq.segments] == [Leg, Hover, Circle]
    np.testing.assert_allclose(seq.start_ned_m, [0.0, 1.0, 0.0])
    joins = np.cumsum([s.duration_s for s in seq.segments])[:-1]
    np.testing.assert_allclose(seq.segment_starts_s, [0.0, *joins])
    for t_j in joins:
        left, right = seq.reference(t_j - 1e-9), seq.reference(t_j + 1e-9)
        np.testing.assert_allclose(left, right, atol=1e-7)
    assert seq.lap_index(joins[1] - 1e-6) == -1 and seq.lap_index(joins[1] + 1e-6) == 0
    np.testing.assert_allclose(seq.lap_starts_s, main.lap_starts_s + joins[1])
    t = np.linspace(joins[1], seq.duration_s, 500)
    np.testing.assert_allclose(seq.reference(t), main.reference(t - joins[1]), atol=1e-12)


def test_sequence_yaw_follows_active_segment():
    seq = Sequence((Hover((0, 0, -1), 1.0, heading_rad=0.3), Hover((0, 0, -1), 1.0, 1.2)))
    np.testing.assert_allclose(seq.yaw_rad(np.array([-1.0, 0.5, 1.5, 9.0])), [0.3, 0.3, 1.2, 1.2])
    assert seq.yaw_rad(0.5) == 0.3
    # a nested sequence (with_takeoff of a configured `type: sequence`) has no heading of its
    # own: its active segment's yaw (raised AttributeError)
    outer = Sequence((Hover((0, 0, -1), 1.0, heading_rad=0.1), seq))
    np.testing.assert_allclose(outer.yaw_rad(np.array([0.5, 1.5, 2.5])), [0.1, 0.3, 1.2])


def test_missions_are_frozen_and_comparable():
    with pytest.raises(AttributeError):
        PAPER_LAPS.laps = 3  # type: ignore[misc]
    assert WaypointLaps([0, 0, -1.5], np.array([3.6, 0, -1.5]), 5, 2.7, 3.0) == PAPER_LAPS
    assert hash(PAPER_LAPS) == hash(WaypointLaps((0, 0, -1.5), (3.6, 0, -1.5), 5, 2.7, 3.0))


def test_sequence_accepts_a_list_and_ramp_may_fill_the_whole_circle():
    full = Circle((0, 0, -2), 1.0, 2.0, 1, ramp_s=2 * math.pi * 1.0 / 2.0)  # no cruise at all
    assert full.duration_s == pytest.approx(2 * full.ramp_s)
    seq = Sequence([Hover(full.start_ned_m, 1.0), full])
    assert isinstance(seq.segments, tuple) and seq.duration_s == pytest.approx(1 + full.duration_s)
    speed = np.linalg.norm(seq.reference(np.linspace(0, seq.duration_s, 2001))[:, 3:], axis=1)
    assert speed.max() == pytest.approx(2.0, rel=1e-4) and speed.max() <= 2.0 + 1e-9


def test_mission_package_is_pure():
    import ast
    import pathlib

    import repc_companion.mission as pkg

    allowed = {"__future__", "dataclasses", "functools", "math", "collections", "typing", "numpy"}
    for path in pathlib.Path(pkg.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert name.split(".")[0] in allowed or name.startswith("repc_companion.mission"), (
                    path.name,
                    name,
                )
