"""Sensors: IMU (delta-velocity form) and a position/velocity source (motion capture or visual
odometry) with injected Gaussian noise regions (paper sect. 3.2.2, 3.2.3) and VO whose noise
grows with speed and altitude (sect. 3.4).

Every measurement carries the variance that generated it: the plant "broadcasts the changing
uncertainty to the state estimator" as the paper does, so the estimator's covariance is honest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NoiseRegion:
    """Extra white position noise ``sigma_m`` while ``min_m <= coord < max_m``.

    coord is one of 'x', 'y', 'z' (NED, m) or 'altitude' (= -z, m).
    """

    coord: str
    min_m: float
    max_m: float
    sigma_m: float

    def active(self, pos_ned_m: np.ndarray) -> bool:
        """True when the (3,) true position is inside the region."""
        value = -pos_ned_m[2] if self.coord == "altitude" else pos_ned_m["xyz".index(self.coord)]
        return self.min_m <= value < self.max_m


def injected_sigma_m(regions: tuple[NoiseRegion, ...], pos_ned_m: np.ndarray) -> float:
    """Largest injected sigma (m) among the regions containing pos_ned_m (0 if none)."""
    return max((r.sigma_m for r in regions if r.active(pos_ned_m)), default=0.0)


@dataclass
class Measurement:
    """One position/velocity measurement.

    z : (3,) position NED m, or (6,) position then velocity NED m/s (VO).
    var : same shape as z, per-component variance (the measurement covariance is diag(var)).
    quality : 0..100 (ODOMETRY.quality semantics).
    """

    z: np.ndarray
    var: np.ndarray
    quality: int


class Imu:
    """Mean acceleration over one period in NED (delta-velocity / dt), with a random-walk bias
    and white noise, both expressed in NED (strapdown integration by the autopilot assumed).
    """

    def __init__(
        self,
        accel_noise_m_s2: float,
        bias_init_sigma_m_s2: float,
        bias_walk_m_s2: float,
        rng: np.random.Generator,
    ):
        self.accel_noise_m_s2 = accel_noise_m_s2
        self.bias_walk_m_s2 = bias_walk_m_s2
        self.bias_init_sigma_m_s2 = bias_init_sigma_m_s2
        self._rng = rng
        self.bias_ned_m_s2 = rng.normal(0.0, bias_init_sigma_m_s2, 3)

    def measure(
        self, vel_start_ned_m_s: np.ndarray, vel_end_ned_m_s: np.ndarray, dt_s: float
    ) -> np.ndarray:
        """(3,) measured NED acceleration (gravity removed) over the period."""
        self.bias_ned_m_s2 = self.bias_ned_m_s2 + self._rng.normal(0.0, self.bias_walk_m_s2, 3)
        true_accel = (vel_end_ned_m_s - vel_start_ned_m_s) / dt_s
        return true_accel + self.bias_ned_m_s2 + self._rng.normal(0.0, self.accel_noise_m_s2, 3)


class MocapSource:
    """Motion capture position with base noise plus injected noise regions."""

    def __init__(self, sigma_m: float, regions: tuple[NoiseRegion, ...], rng: np.random.Generator):
        self.sigma_m = sigma_m
        self.regions = regions
        self._rng = rng

    def sigma_now_m(self, pos_ned_m: np.ndarray) -> float:
        """Total position sigma (m) in force at the true position."""
        inj = injected_sigma_m(self.regions, pos_ned_m)
        return math.sqrt(self.sigma_m**2 + inj**2)

    def measure(self, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray) -> Measurement:
        """Noisy position of the (3,) true position; velocity is unused by mocap."""
        sigma = self.sigma_now_m(pos_ned_m)
        z = pos_ned_m + self._rng.normal(0.0, sigma, 3)
        return Measurement(z, np.full(3, sigma * sigma), 100)


class VisualOdometry:
    """Visual odometry: position and velocity whose noise grows with speed and altitude.

    sigma_vel_i = vel_sigma_m_s + vel_per_speed * |v_i| + vel_per_altitude_1_s * altitude
    sigma_pos   = pos_sigma_m + pos_per_altitude * altitude  (plus noise regions)
    quality = 100 * clip(1 - mean(sigma_vel) / sigma_vel_at_zero_quality, 0, 1)
    """

    def __init__(
        self,
        pos_sigma_m: float,
        pos_per_altitude: float,
        vel_sigma_m_s: float,
        vel_per_speed: float,
        vel_per_altitude_1_s: float,
        sigma_vel_at_zero_quality_m_s: float,
        regions: tuple[NoiseRegion, ...],
        rng: np.random.Generator,
    ):
        self.pos_sigma_m = pos_sigma_m
        self.pos_per_altitude = pos_per_altitude
        self.vel_sigma_m_s = vel_sigma_m_s
        self.vel_per_speed = vel_per_speed
        self.vel_per_altitude_1_s = vel_per_altitude_1_s
        self.sigma_zero_q = sigma_vel_at_zero_quality_m_s
        self.regions = regions
        self._rng = rng

    def sigmas(
        self, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """((3,) position sigma m, (3,) velocity sigma m/s) at the true state."""
        alt = max(-pos_ned_m[2], 0.0)
        inj = injected_sigma_m(self.regions, pos_ned_m)
        sp = math.sqrt((self.pos_sigma_m + self.pos_per_altitude * alt) ** 2 + inj**2)
        sv = (
            self.vel_sigma_m_s
            + self.vel_per_speed * np.abs(vel_ned_m_s)
            + self.vel_per_altitude_1_s * alt
        )
        return np.full(3, sp), sv

    def sigma_now_m(self, pos_ned_m: np.ndarray) -> float:
        """Position sigma (m) in force (for the truth log)."""
        return float(self.sigmas(pos_ned_m, np.zeros(3))[0][0])

    def measure(self, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray) -> Measurement:
        """Noisy (6,) [position, velocity] of the true state with its variance and quality."""
        sp, sv = self.sigmas(pos_ned_m, vel_ned_m_s)
        sig = np.concatenate([sp, sv])
        z = np.concatenate([pos_ned_m, vel_ned_m_s]) + self._rng.normal(0.0, 1.0, 6) * sig
        quality = round(100.0 * min(max(1.0 - float(sv.mean()) / self.sigma_zero_q, 0.0), 1.0))
        return Measurement(z, sig * sig, quality)
