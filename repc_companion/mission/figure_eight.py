"""Horizontal figure eight (lemniscate of Gerono) flown at constant speed."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from repc_companion.mission._numeric import clip
from repc_companion.mission._validate import Checker
from repc_companion.mission.planar import PlanarCurve

_NODES = 4096  # arc-length table intervals per lap
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)


def _gerono(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit lemniscate of Gerono q = (sin th, sin th cos th): points (K, 2), dq/dth (K, 2)."""
    sin, cos = np.sin(theta), np.cos(theta)
    return np.stack([sin, sin * cos], axis=1), np.stack([cos, np.cos(2.0 * theta)], axis=1)


@functools.cache
def _unit_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length s_i (nodes + 1,), angle th_i and dth/ds at the nodes, for one unit lap.

    Arc lengths by 6-point Gauss-Legendre per interval (|dq/dth| is smooth and never zero:
    cos th and cos 2th do not vanish together), accurate to rounding.
    """
    theta = np.linspace(0.0, 2.0 * np.pi, _NODES + 1)
    half = 0.5 * np.diff(theta)
    mid = 0.5 * (theta[:-1] + theta[1:])
    pts = mid[:, None] + half[:, None] * _GAUSS_X[None, :]
    speed = np.linalg.norm(_gerono(pts.ravel())[1], axis=1).reshape(pts.shape)
    arc = np.concatenate([[0.0], np.cumsum(half * (speed @ _GAUSS_W))])
    slope = 1.0 / np.linalg.norm(_gerono(theta)[1], axis=1)
    return arc, theta, slope


@dataclass(frozen=True)
class FigureEight(PlanarCurve):
    """``laps`` laps of a horizontal lemniscate of Gerono at ``speed_m_s`` with smooth ramps.

    With a = size_m / 2 the in-plane curve is (north, east) = (a sin th, a sin th cos th):
    ``size_m`` is the tip-to-tip length along north, the width along east is size_m / 2.
    It starts at the center (the crossing point) heading north-east; one lap = both lobes
    (th from 0 to 2 pi). The speed is exactly ``speed_m_s`` at cruise (arc-length
    parameterization from a fine table with C1 Hermite interpolation of th(s); positions and
    velocities agree to ~1e-9 relative).
    """

    center_ned_m: tuple[float, float, float]
    size_m: float
    speed_m_s: float
    laps: int
    ramp_s: float = 1.0
    heading_rad: float = 0.0

    def __post_init__(self) -> None:
        c = Checker(type(self).__name__)
        self._setup(c, "horizontal", size_m=c.positive("size_m", self.size_m))

    @property
    def lap_length_m(self) -> float:
        return 0.5 * self.size_m * _unit_table()[0][-1]

    def _curve(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        arc, theta, slope = _unit_table()
        scale = 0.5 * self.size_m
        lap_len = arc[-1]
        s_unit = s_m / scale
        lap = np.floor(s_unit / lap_len)
        s_in = clip(s_unit - lap * lap_len, 0.0, lap_len)
        i = clip(np.searchsorted(arc, s_in, side="right") - 1, 0, _NODES - 1)
        h = arc[i + 1] - arc[i]
        u = (s_in - arc[i]) / h
        u2, u3 = u * u, u * u * u
        th = (
            (2 * u3 - 3 * u2 + 1) * theta[i]
            + (u3 - 2 * u2 + u) * h * slope[i]
            + (-2 * u3 + 3 * u2) * theta[i + 1]
            + (u3 - u2) * h * slope[i + 1]
        )
        q, dq = _gerono(th)
        tangent = dq / np.linalg.norm(dq, axis=1, keepdims=True)
        return scale * q, tangent
