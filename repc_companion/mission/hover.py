"""Hover: hold one position for a given time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from repc_companion.mission._validate import Checker, normalize
from repc_companion.mission.base import STATE_DIM, Mission


@dataclass(frozen=True)
class Hover(Mission):
    """Hold ``pos_ned_m`` (NED m) at rest for ``duration_s`` (> 0). No laps."""

    pos_ned_m: tuple[float, float, float]
    duration_s: float
    heading_rad: float = 0.0

    _POSITION_FIELDS = ("pos_ned_m",)

    def __post_init__(self) -> None:
        c = Checker(type(self).__name__)
        normalize(
            self,
            pos_ned_m=c.vec3("pos_ned_m", self.pos_ned_m),
            duration_s=c.positive("duration_s", self.duration_s),
            heading_rad=c.finite("heading_rad", self.heading_rad),
            _lap_starts_s=np.zeros(0),
        )

    def _sample(self, t_s: np.ndarray) -> np.ndarray:
        out = np.zeros((t_s.shape[0], STATE_DIM))
        out[:, :3] = self.pos_ned_m
        return out
