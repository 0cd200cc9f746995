"""Straight-line missions with trapezoidal speed profiles: :class:`Leg` and :class:`WaypointLaps`.

Lap convention of :class:`WaypointLaps`: one lap is A -> B -> A (two legs). The mission
starts at rest at A and ends at rest at A after ``laps`` laps. ``dwell_s`` is a rest at each
turn-around point between two legs (at B, and at A between laps; not before the first leg or
after the last), so ``duration_s = 2 laps T_leg + (2 laps - 1) dwell_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from repc_companion.mission._validate import Checker, normalize
from repc_companion.mission.base import Mission, line_states
from repc_companion.mission.profile import TrapezoidProfile


def _line_profile(
    c: Checker,
    p0_field: str,
    p0: object,
    p1_field: str,
    p1: object,
    peak_speed_m_s: object,
    accel_m_s2: object,
) -> tuple[tuple[float, ...], tuple[float, ...], np.ndarray, TrapezoidProfile]:
    """Validate a straight segment; returns (p0, p1, unit direction (3,), profile)."""
    a, b = c.vec3(p0_field, p0), c.vec3(p1_field, p1)
    peak = c.positive("peak_speed_m_s", peak_speed_m_s)
    accel = c.positive("accel_m_s2", accel_m_s2)
    delta = np.subtract(b, a)
    length = float(np.linalg.norm(delta))
    if length <= 1e-9:
        raise c.fail(p1_field, f"must differ from {p0_field} {list(a)}, got {list(b)}")
    return a, b, delta / length, TrapezoidProfile(length, peak, accel)


@dataclass(frozen=True)
class Leg(Mission):
    """One straight transfer from ``from_ned_m`` to ``to_ned_m`` (NED m), at rest at both ends,
    trapezoidal speed (peak ``peak_speed_m_s``, acceleration ``accel_m_s2``). No laps."""

    from_ned_m: tuple[float, float, float]
    to_ned_m: tuple[float, float, float]
    peak_speed_m_s: float
    accel_m_s2: float
    heading_rad: float = 0.0

    _POSITION_FIELDS = ("from_ned_m", "to_ned_m")

    def __post_init__(self) -> None:
        c = Checker(type(self).__name__)
        p0, p1, unit, prof = _line_profile(
            c, "from_ned_m", self.from_ned_m, "to_ned_m", self.to_ned_m,
            self.peak_speed_m_s, self.accel_m_s2,
        )  # fmt: skip
        normalize(
            self,
            from_ned_m=p0,
            to_ned_m=p1,
            peak_speed_m_s=prof.peak_speed_m_s,
            accel_m_s2=prof.accel_m_s2,
            heading_rad=c.finite("heading_rad", self.heading_rad),
            _unit=unit,
            _profile=prof,
            _lap_starts_s=np.zeros(0),
        )

    @property
    def duration_s(self) -> float:
        return self._profile.duration_s

    @property
    def actual_peak_speed_m_s(self) -> float:
        """Peak speed actually reached (lower than configured when the leg is short)."""
        return self._profile.actual_peak_speed_m_s

    def _sample(self, t_s: np.ndarray) -> np.ndarray:
        s, sdot = self._profile.evaluate(t_s)
        return line_states(np.asarray(self.from_ned_m), self._unit, s, sdot)


@dataclass(frozen=True)
class WaypointLaps(Mission):
    """Back-and-forth laps A -> B -> A between ``a_ned_m`` and ``b_ned_m`` (NED m).

    Each leg has a trapezoidal speed profile (peak ``peak_speed_m_s``, acceleration
    ``accel_m_s2``), triangular when the leg is shorter than ``peak^2 / accel`` (then see
    :attr:`actual_peak_speed_m_s`). Velocity is continuous (zero at each turn-around).
    The paper's linear trajectory: 5 laps, waypoints ~3.6 m apart, peak 2.7 m/s (3.6 m/s for
    the aggressive case).
    """

    a_ned_m: tuple[float, float, float]
    b_ned_m: tuple[float, float, float]
    laps: int
    peak_speed_m_s: float
    accel_m_s2: float
    dwell_s: float = 0.0
    heading_rad: float = 0.0

    _POSITION_FIELDS = ("a_ned_m", "b_ned_m")

    def __post_init__(self) -> None:
        c = Checker(type(self).__name__)
        a, b, unit, prof = _line_profile(
            c, "a_ned_m", self.a_ned_m, "b_ned_m", self.b_ned_m,
            self.peak_speed_m_s, self.accel_m_s2,
        )  # fmt: skip
        laps = c.count("laps", self.laps)
        dwell = c.non_negative("dwell_s", self.dwell_s)
        leg_period_s = prof.duration_s + dwell
        normalize(
            self,
            a_ned_m=a,
            b_ned_m=b,
            laps=laps,
            peak_speed_m_s=prof.peak_speed_m_s,
            accel_m_s2=prof.accel_m_s2,
            dwell_s=dwell,
            heading_rad=c.finite("heading_rad", self.heading_rad),
            _unit=unit,
            _profile=prof,
            _leg_period_s=leg_period_s,
            _lap_starts_s=2.0 * leg_period_s * np.arange(laps, dtype=float),
        )

    @property
    def leg_duration_s(self) -> float:
        """Duration of one leg (A -> B), s, excluding the dwell."""
        return self._profile.duration_s

    @property
    def duration_s(self) -> float:
        return 2 * self.laps * self.leg_duration_s + (2 * self.laps - 1) * self.dwell_s

    @property
    def actual_peak_speed_m_s(self) -> float:
        """Peak speed actually reached (lower than configured when the legs are short)."""
        return self._profile.actual_peak_speed_m_s

    def _sample(self, t_s: np.ndarray) -> np.ndarray:
        leg = np.minimum(np.floor(t_s / self._leg_period_s), 2 * self.laps - 1)
        s, sdot = self._profile.evaluate(t_s - leg * self._leg_period_s)
        backwards = (leg % 2 == 1)[:, None]
        origin = np.where(backwards, np.asarray(self.b_ned_m), np.asarray(self.a_ned_m))
        unit = np.where(backwards, -self._unit, self._unit)
        return line_states(origin, unit, s, sdot)


def takeoff(
    to_ned_m,
    climb_speed_m_s: float,
    *,
    from_ned_m=None,
    accel_m_s2: float = 0.5,
    heading_rad: float = 0.0,
) -> Leg:
    """A climb from ``from_ned_m`` (default: below ``to_ned_m`` at z = 0) to ``to_ned_m``.

    Raises ValueError unless ``to_ned_m`` is above the start (smaller NED z).
    """
    c = Checker("takeoff")
    to = c.vec3("to_ned_m", to_ned_m)
    start = (to[0], to[1], 0.0) if from_ned_m is None else c.vec3("from_ned_m", from_ned_m)
    if not to[2] < start[2]:
        raise c.fail(
            "to_ned_m", f"must be above from_ned_m {list(start)} (smaller z), got {list(to)}"
        )
    speed = c.positive("climb_speed_m_s", climb_speed_m_s)
    return Leg(start, to, speed, c.positive("accel_m_s2", accel_m_s2), heading_rad)
