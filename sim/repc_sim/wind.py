"""Wind: constant + Dryden-like turbulence + a field of fans (paper sect. 3.2.4).

Fan jet model (per fan at position c with unit axis a, exit speed v0, radius r0):
    axial distance d = (p - c) . a  (no wind behind the fan, d < 0),
    radial distance r = |p - c - d a|,
    centre-line speed u(d) = v0 / (1 + d / decay_length_m),
    jet half-width w(d) = r0 + spread * d,
    wind = sum over fans of u(d) exp(-(r / w)^2) a.
So the speed right in front of a fan is v0 (~6 m/s in the paper) and it decays with distance
from the fan and from its axis.

Turbulence: each NED axis is a first-order Gauss-Markov process (the Dryden spectrum's
first-order form) with standard deviation sigma_m_s and correlation time
length_scale_m / reference_speed_m_s, discretized exactly at the control period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Fan:
    """One fan: centre (3,) NED m, unit flow axis (3,) NED, exit speed, radius, decay."""

    pos_ned_m: np.ndarray
    axis_ned: np.ndarray
    exit_speed_m_s: float
    radius_m: float
    decay_length_m: float
    spread: float


class FanField:
    """Sum of fan jets; vectorized over fans."""

    def __init__(self, fans: list[Fan]):
        self.fans = fans
        self._c = np.array([f.pos_ned_m for f in fans], dtype=float).reshape(-1, 3)
        self._a = np.array([f.axis_ned for f in fans], dtype=float).reshape(-1, 3)
        self._v0 = np.array([f.exit_speed_m_s for f in fans])
        self._r0 = np.array([f.radius_m for f in fans])
        self._dl = np.array([f.decay_length_m for f in fans])
        self._sp = np.array([f.spread for f in fans])

    def velocity_ned_m_s(self, pos_ned_m: np.ndarray) -> np.ndarray:
        """(3,) wind at a (3,) NED position."""
        if not self.fans:
            return np.zeros(3)
        rel = pos_ned_m - self._c  # (k, 3)
        d = np.einsum("ij,ij->i", rel, self._a)
        radial = rel - d[:, None] * self._a
        r = np.sqrt(np.einsum("ij,ij->i", radial, radial))
        dpos = np.maximum(d, 0.0)
        speed = (
            self._v0 / (1.0 + dpos / self._dl) * np.exp(-((r / (self._r0 + self._sp * dpos)) ** 2))
        )
        speed = np.where(d >= 0.0, speed, 0.0)
        return speed @ self._a


def fan_ring(
    count: int,
    radius_m: float,
    center_ned_m: np.ndarray,
    aim_offset_deg: float,
    exit_speed_m_s: float,
    fan_radius_m: float,
    decay_length_m: float,
    spread: float,
) -> list[Fan]:
    """``count`` fans evenly on a horizontal ring, each aimed at the centre rotated by
    ``aim_offset_deg`` about the down axis (0 = straight at the centre)."""
    fans = []
    off = math.radians(aim_offset_deg)
    for i in range(count):
        ang = 2.0 * math.pi * i / count
        pos = np.asarray(center_ned_m, float) + radius_m * np.array(
            [math.cos(ang), math.sin(ang), 0.0]
        )
        inward = ang + math.pi + off
        axis = np.array([math.cos(inward), math.sin(inward), 0.0])
        fans.append(Fan(pos, axis, exit_speed_m_s, fan_radius_m, decay_length_m, spread))
    return fans


class Turbulence:
    """Per-axis first-order Gauss-Markov turbulence (3,) NED, seeded."""

    def __init__(self, sigma_m_s: float, correlation_time_s: float, rng: np.random.Generator):
        self.sigma_m_s = sigma_m_s
        self._tau = correlation_time_s
        self._rng = rng
        self.value = rng.normal(0.0, sigma_m_s, 3) if sigma_m_s > 0 else np.zeros(3)

    def step(self, dt_s: float) -> np.ndarray:
        """Advance by dt_s and return the (3,) turbulence velocity."""
        if self.sigma_m_s <= 0.0:
            return self.value
        a = math.exp(-dt_s / self._tau)
        self.value = a * self.value + self.sigma_m_s * math.sqrt(1 - a * a) * self._rng.normal(
            size=3
        )
        return self.value


class WindModel:
    """Total wind = constant + turbulence + fans."""

    def __init__(self, constant_ned_m_s: np.ndarray, turbulence: Turbulence, fans: FanField):
        self.constant_ned_m_s = np.asarray(constant_ned_m_s, float)
        self.turbulence = turbulence
        self.fans = fans

    def step(self, pos_ned_m: np.ndarray, dt_s: float) -> np.ndarray:
        """Advance the turbulence by dt_s and return the (3,) wind at pos_ned_m."""
        return (
            self.constant_ned_m_s
            + self.turbulence.step(dt_s)
            + self.fans.velocity_ned_m_s(pos_ned_m)
        )
