"""One-dimensional speed profiles along a path: arc length s(t) and speed ds/dt(t).

Both profiles start and end at rest, are vectorized over time and never exceed their
configured speed. Times outside ``[0, duration_s]`` are clipped (rest at either end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrapezoidProfile:
    """Trapezoidal speed profile over ``distance_m``: accelerate, cruise, decelerate.

    When the distance is too short to reach ``peak_speed_m_s`` (distance < v^2 / a) the
    profile is triangular and its actual peak is ``sqrt(distance_m * accel_m_s2)``.
    Arguments are assumed validated by the owning mission.
    """

    distance_m: float
    peak_speed_m_s: float
    accel_m_s2: float

    @property
    def actual_peak_speed_m_s(self) -> float:
        return min(self.peak_speed_m_s, math.sqrt(self.distance_m * self.accel_m_s2))

    @property
    def accel_time_s(self) -> float:
        return self.actual_peak_speed_m_s / self.accel_m_s2

    @property
    def cruise_time_s(self) -> float:
        vp = self.actual_peak_speed_m_s
        return max(0.0, (self.distance_m - vp * vp / self.accel_m_s2) / vp)

    @property
    def duration_s(self) -> float:
        return 2.0 * self.accel_time_s + self.cruise_time_s

    def evaluate(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length (m) and speed (m/s) at times ``t_s``, each with the shape of ``t_s``."""
        a, vp = self.accel_m_s2, self.actual_peak_speed_m_s
        ta, tc, dur = self.accel_time_s, self.cruise_time_s, self.duration_s
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, dur)
        rem = dur - t
        accel, decel = t < ta, t > ta + tc
        s = np.where(
            accel,
            0.5 * a * t * t,
            np.where(decel, self.distance_m - 0.5 * a * rem * rem, 0.5 * vp * ta + vp * (t - ta)),
        )
        sdot = np.where(accel, a * t, np.where(decel, a * rem, vp))
        return s, np.minimum(sdot, vp)


def _smoothstep(tau: np.ndarray) -> np.ndarray:
    return tau * tau * (3.0 - 2.0 * tau)


def _smoothstep_integral(tau: np.ndarray) -> np.ndarray:
    return tau**3 - 0.5 * tau**4


@dataclass(frozen=True)
class RampProfile:
    """Constant ``speed_m_s`` over ``distance_m`` with smooth ramps of ``ramp_s`` at both ends.

    The ramp speed is ``speed_m_s * h(t / ramp_s)`` with the smoothstep h(x) = 3x^2 - 2x^3, so
    speed and tangential acceleration are continuous and start/end at zero. Each ramp covers
    ``speed_m_s * ramp_s / 2``; requires ``speed_m_s * ramp_s <= distance_m``.
    """

    distance_m: float
    speed_m_s: float
    ramp_s: float

    @property
    def ramp_distance_m(self) -> float:
        return 0.5 * self.speed_m_s * self.ramp_s

    @property
    def duration_s(self) -> float:
        cruise_m = self.distance_m - 2.0 * self.ramp_distance_m
        return 2.0 * self.ramp_s + max(0.0, cruise_m) / self.speed_m_s

    def evaluate(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length (m) and speed (m/s) at times ``t_s``, each with the shape of ``t_s``."""
        v, tr, dur = self.speed_m_s, self.ramp_s, self.duration_s
        t = np.clip(np.asarray(t_s, dtype=float), 0.0, dur)
        up = np.clip(t / tr, 0.0, 1.0)
        down = np.clip((dur - t) / tr, 0.0, 1.0)
        ramp_up, ramp_down = t < tr, t > dur - tr
        s = np.where(
            ramp_up,
            v * tr * _smoothstep_integral(up),
            np.where(
                ramp_down,
                self.distance_m - v * tr * _smoothstep_integral(down),
                self.ramp_distance_m + v * (t - tr),
            ),
        )
        sdot = np.where(ramp_up, v * _smoothstep(up), np.where(ramp_down, v * _smoothstep(down), v))
        return s, sdot


def time_at_distance(profile: TrapezoidProfile | RampProfile, s_m: np.ndarray) -> np.ndarray:
    """First time (s) at which ``profile`` reaches arc lengths ``s_m`` (bisection; shape of s_m).

    For construction-time use (lap start times); s(t) is non-decreasing.
    """
    target = np.asarray(s_m, dtype=float)
    lo = np.zeros_like(target)
    hi = np.full_like(target, profile.duration_s)
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        reached = profile.evaluate(mid)[0] >= target
        hi = np.where(reached, mid, hi)
        lo = np.where(reached, lo, mid)
    return np.where(target <= 0.0, 0.0, hi)
