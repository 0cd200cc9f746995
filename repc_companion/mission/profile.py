"""One-dimensional speed profiles along a path: arc length s(t) and speed ds/dt(t).

Both profiles start and end at rest, are vectorized over time and never exceed their
configured speed. Times outside ``[0, duration_s]`` are clipped (rest at either end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from repc_companion.mission._numeric import clip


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
        """Arc length (m) and speed (m/s) at times ``t_s``, each with the shape of ``t_s``.

        With t1 = min(t, ta), t2 = clip(t - ta, 0, tc), t3 = clip(t - ta - tc, 0, ta):
        s = a t1^2 / 2 + vp t2 + vp t3 - a t3^2 / 2 and ds/dt = a (t1 - t3).
        """
        a, vp = self.accel_m_s2, self.actual_peak_speed_m_s
        ta, tc = self.accel_time_s, self.cruise_time_s
        t = np.asarray(t_s, dtype=float)
        t1 = clip(t, 0.0, ta)
        t2 = clip(t - ta, 0.0, tc)
        t3 = clip(t - (ta + tc), 0.0, ta)
        s = (0.5 * a) * (t1 * t1 - t3 * t3) + vp * (t2 + t3)
        return s, np.minimum(a * (t1 - t3), vp)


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
        """Arc length (m) and speed (m/s) at times ``t_s``, each with the shape of ``t_s``.

        With up = clip(t / tr, 0, 1) and down = clip((T - t) / tr, 0, 1) (the ramps do not
        overlap): s = v tr (I(up) + 1/2 - I(down)) + v clip(t - tr, 0, T - 2 tr) and
        ds/dt = v (h(up) + h(down) - 1), I the integral of the smoothstep h.
        """
        v, tr, dur = self.speed_m_s, self.ramp_s, self.duration_s
        t = np.asarray(t_s, dtype=float)
        up = clip(t * (1.0 / tr), 0.0, 1.0)
        down = clip((dur - t) * (1.0 / tr), 0.0, 1.0)
        cruise = clip(t - tr, 0.0, max(0.0, dur - 2.0 * tr))
        s = (v * tr) * (_smoothstep_integral(up) - _smoothstep_integral(down) + 0.5) + v * cruise
        sdot = v * (_smoothstep(up) + _smoothstep(down) - 1.0)
        return s, clip(sdot, 0.0, v)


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
