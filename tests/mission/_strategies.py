"""Hypothesis strategies for valid missions of every type (bounded, flyable parameters)."""

from __future__ import annotations

import math

from hypothesis import strategies as st

from repc_companion.mission import Circle, FigureEight, Hover, Leg, WaypointLaps, with_takeoff

coord = st.floats(-5.0, 5.0, allow_nan=False)
vec3 = st.tuples(coord, coord, st.floats(-4.0, -0.5))
speed = st.floats(0.2, 5.0)
accel = st.floats(0.5, 10.0)
laps = st.integers(1, 4)


@st.composite
def hovers(draw):
    return Hover(draw(vec3), draw(st.floats(0.1, 10.0)), draw(st.floats(-3.0, 3.0)))


@st.composite
def legs(draw):
    a = draw(vec3)
    b = draw(vec3.filter(lambda b: math.dist(a, b) > 0.05))
    return Leg(a, b, draw(speed), draw(accel))


@st.composite
def waypoint_laps(draw):
    a = draw(vec3)
    b = draw(vec3.filter(lambda b: math.dist(a, b) > 0.05))
    return WaypointLaps(a, b, draw(laps), draw(speed), draw(accel), draw(st.floats(0.0, 2.0)))


@st.composite
def circles(draw):
    radius, v, n = draw(st.floats(0.3, 4.0)), draw(speed), draw(laps)
    ramp = draw(st.floats(0.05, 1.0)) * (n * 2 * math.pi * radius) / v
    plane = draw(st.sampled_from(["horizontal", "vertical"]))
    return Circle(draw(vec3), radius, v, n, plane, ramp)


@st.composite
def figure_eights(draw):
    size, v, n = draw(st.floats(0.6, 8.0)), draw(speed), draw(laps)
    ramp = draw(st.floats(0.05, 1.0)) * (n * 3.0 * size) / v  # lap length ~3.05 size
    return FigureEight(draw(vec3), size, v, n, ramp)


@st.composite
def sequences(draw):
    main = draw(st.one_of(waypoint_laps(), circles(), figure_eights()))
    start = main.start_ned_m
    return with_takeoff(
        main,
        draw(st.floats(0.2, 2.0)),
        from_ned_m=(start[0], start[1], start[2] + draw(st.floats(0.3, 3.0))),
        accel_m_s2=draw(accel),
        hover_s=draw(st.sampled_from([0.0, 0.5, 2.0])),
    )


any_mission = st.one_of(hovers(), legs(), waypoint_laps(), circles(), figure_eights(), sequences())


def peak_speed(mission) -> float:
    """The configured speed bound of a mission (max over segments)."""
    if hasattr(mission, "segments"):
        return max(peak_speed(s) for s in mission.segments)
    for name in ("peak_speed_m_s", "speed_m_s"):
        if hasattr(mission, name):
            return getattr(mission, name)
    return 0.0
