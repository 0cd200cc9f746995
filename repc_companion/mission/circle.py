"""Constant-speed circle, horizontal or vertical."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from repc_companion.mission._validate import Checker
from repc_companion.mission.planar import PLANE_AXES, PlanarCurve


@dataclass(frozen=True)
class Circle(PlanarCurve):
    """``laps`` laps of a circle of ``radius_m`` around ``center_ned_m`` at ``speed_m_s``,
    with smooth speed ramps of ``ramp_s`` at the start and the end (continuous from rest).

    Angle phi = s / radius_m, in-plane point radius (cos phi, sin phi), starting at phi = 0.

    * ``plane="horizontal"``: (north, east) plane. Starts north of the center, heads east
      (clockwise seen from above).
    * ``plane="vertical"``: (east, down) plane, i.e. the vertical plane facing north (the
      paper's Fig. 13). Starts east of the center at the center's height and heads down first.
      The lowest point is at z = center_z + radius_m (height ``min_height_m``), so "below one
      meter in height" is set with the center and the radius, e.g. center z = -1.6 m and
      radius 1.0 m give a lowest height of 0.6 m.
    """

    center_ned_m: tuple[float, float, float]
    radius_m: float
    speed_m_s: float
    laps: int
    plane: str = "horizontal"
    ramp_s: float = 1.0
    heading_rad: float = 0.0

    def __post_init__(self) -> None:
        c = Checker(type(self).__name__)
        self._setup(
            c,
            c.choice("plane", self.plane, tuple(PLANE_AXES)),
            radius_m=c.positive("radius_m", self.radius_m),
            plane=self.plane,
        )

    @property
    def lap_length_m(self) -> float:
        return 2.0 * np.pi * self.radius_m

    @property
    def centripetal_accel_m_s2(self) -> float:
        """Acceleration needed at cruise speed, speed^2 / radius (m/s^2)."""
        return self.speed_m_s**2 / self.radius_m

    @property
    def min_height_m(self) -> float:
        """Lowest height (-z, m) reached on the circle."""
        drop = self.radius_m if self.plane == "vertical" else 0.0
        return -(self.center_ned_m[2] + drop)

    def _curve(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        phi = s_m / self.radius_m
        cos, sin = np.cos(phi), np.sin(phi)
        return self.radius_m * np.stack([cos, sin], axis=1), np.stack([-sin, cos], axis=1)
