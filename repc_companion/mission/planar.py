"""Closed planar curves flown at constant speed with smooth ramps (:class:`PlanarCurve`).

A curve is given by its arc-length parameterization in a plane spanned by two NED axes
(e1, e2): the in-plane point q(s) (2,) and unit tangent dq/ds (2,). The speed law along the
curve is a :class:`~repc_companion.mission.profile.RampProfile`, so the velocity is continuous
from rest and the speed never exceeds ``speed_m_s``. One lap = one closed traversal of the
curve (the ramps are inside the first and the last lap).
"""

from __future__ import annotations

import numpy as np

from repc_companion.mission._validate import Checker, normalize
from repc_companion.mission.base import STATE_DIM, Mission
from repc_companion.mission.profile import RampProfile, time_at_distance

#: In-plane axes (rows e1, e2) in NED. "vertical" is the north-facing (y, z) = (east, down)
#: plane, as the paper's Fig. 13.
PLANE_AXES = {
    "horizontal": np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "vertical": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
}


class PlanarCurve(Mission):
    """Shared machinery; subclasses set ``center_ned_m``, ``speed_m_s``, ``laps``, ``ramp_s``,
    ``heading_rad``, call :meth:`_setup` from ``__post_init__`` and implement
    :meth:`_curve` and :attr:`lap_length_m`."""

    _POSITION_FIELDS = ("center_ned_m",)
    center_ned_m: tuple[float, float, float]
    speed_m_s: float
    laps: int
    ramp_s: float

    @property
    def lap_length_m(self) -> float:
        """Arc length of one lap, m."""
        raise NotImplementedError

    def _curve(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """In-plane point (K, 2) relative to the center and unit tangent (K, 2) at arc lengths
        ``s_m`` (K,) (any s >= 0; periodic with ``lap_length_m``)."""
        raise NotImplementedError

    def _setup(self, c: Checker, plane_axes: str, **fields: object) -> None:
        """Validate the common fields (plus the subclass's ``fields``) and build the profile."""
        normalize(
            self,
            center_ned_m=c.vec3("center_ned_m", self.center_ned_m),
            speed_m_s=c.positive("speed_m_s", self.speed_m_s),
            laps=c.count("laps", self.laps),
            ramp_s=c.positive("ramp_s", self.ramp_s),
            heading_rad=c.finite("heading_rad", self.heading_rad),
            **fields,
        )
        total_m = self.laps * self.lap_length_m
        ramps_m = self.speed_m_s * self.ramp_s
        if ramps_m > total_m * (1.0 + 1e-12):  # tolerate rounding of ramp_s = arc / speed
            raise c.fail(
                "ramp_s",
                f"the two ramps (speed_m_s * ramp_s = {ramps_m:.6g} m) exceed the mission's "
                f"arc length {total_m:.6g} m, got {self.ramp_s!r}",
            )
        profile = RampProfile(total_m, self.speed_m_s, self.ramp_s)
        laps_m = self.lap_length_m * np.arange(self.laps, dtype=float)
        normalize(
            self,
            _profile=profile,
            _axes=PLANE_AXES[plane_axes],
            _lap_starts_s=time_at_distance(profile, laps_m),
        )

    @property
    def duration_s(self) -> float:
        return self._profile.duration_s

    def _sample(self, t_s: np.ndarray) -> np.ndarray:
        s, sdot = self._profile.evaluate(t_s)
        q, tangent = self._curve(s)
        out = np.empty((t_s.shape[0], STATE_DIM))
        out[:, :3] = np.asarray(self.center_ned_m) + q @ self._axes
        out[:, 3:] = (tangent * sdot[:, None]) @ self._axes
        return out
