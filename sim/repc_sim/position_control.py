"""The autopilot's own position / climb-rate controllers (used by hold, land, takeoff, the
offboard-loss failsafe and ArduPilot's climb-rate interpretation of `thrust`). They run on the
autopilot's estimate, never on truth, and map acceleration to normalized thrust linearly through
the hover-throttle parameter (PX4 MPC_THR_HOVER / ArduPilot MOT_THST_HOVER), as autopilots do.
"""

from __future__ import annotations

import math

import numpy as np

from repc_sim.rigid_body import GRAVITY_M_S2


def attitude_from_accel(
    accel_cmd_ned_m_s2: np.ndarray, yaw_rad: float, hover_throttle: float, tilt_max_rad: float
) -> tuple[np.ndarray, float]:
    """Attitude (4,) q_wxyz and normalized thrust realizing a (3,) NED acceleration command.

    The specific force to produce is f = a - g e3; body z (down) = -f / |f|; thrust is
    hover_throttle * |f| / g. The tilt is limited to tilt_max_rad.
    """
    f = np.asarray(accel_cmd_ned_m_s2, float) - np.array([0.0, 0.0, GRAVITY_M_S2])
    if f[2] > -0.1 * GRAVITY_M_S2:
        f[2] = -0.1 * GRAVITY_M_S2
    horiz = math.hypot(f[0], f[1])
    max_h = -f[2] * math.tan(tilt_max_rad)
    if horiz > max_h:
        f[0:2] *= max_h / horiz
    zb = -f / np.linalg.norm(f)
    xc = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    yb = np.cross(zb, xc)
    yb /= np.linalg.norm(yb)
    xb = np.cross(yb, zb)
    rot = np.column_stack([xb, yb, zb])
    thrust = hover_throttle * float(np.linalg.norm(f)) / GRAVITY_M_S2
    return rot_to_quat(rot), min(max(thrust, 0.0), 1.0)


def rot_to_quat(rot: np.ndarray) -> np.ndarray:
    """(4,) q_wxyz of a (3, 3) rotation matrix (Shepperd's method)."""
    tr = rot[0, 0] + rot[1, 1] + rot[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [
            0.25 * s,
            (rot[2, 1] - rot[1, 2]) / s,
            (rot[0, 2] - rot[2, 0]) / s,
            (rot[1, 0] - rot[0, 1]) / s,
        ]
    elif rot[0, 0] > rot[1, 1] and rot[0, 0] > rot[2, 2]:
        s = 2.0 * math.sqrt(1.0 + rot[0, 0] - rot[1, 1] - rot[2, 2])
        q = [
            (rot[2, 1] - rot[1, 2]) / s,
            0.25 * s,
            (rot[0, 1] + rot[1, 0]) / s,
            (rot[0, 2] + rot[2, 0]) / s,
        ]
    elif rot[1, 1] > rot[2, 2]:
        s = 2.0 * math.sqrt(1.0 + rot[1, 1] - rot[0, 0] - rot[2, 2])
        q = [
            (rot[0, 2] - rot[2, 0]) / s,
            (rot[0, 1] + rot[1, 0]) / s,
            0.25 * s,
            (rot[1, 2] + rot[2, 1]) / s,
        ]
    else:
        s = 2.0 * math.sqrt(1.0 + rot[2, 2] - rot[0, 0] - rot[1, 1])
        q = [
            (rot[1, 0] - rot[0, 1]) / s,
            (rot[0, 2] + rot[2, 0]) / s,
            (rot[1, 2] + rot[2, 1]) / s,
            0.25 * s,
        ]
    q = np.array(q)
    return q if q[0] >= 0 else -q


class PositionController:
    """PD position loop + integral on vertical velocity; or a pure climb-rate loop."""

    def __init__(self, hover_throttle: float, tilt_max_rad: float = math.radians(30.0)):
        self.hover_throttle = hover_throttle
        self.tilt_max_rad = tilt_max_rad
        self.kp_xy, self.kd_xy = 1.8, 2.2
        self.kp_z, self.kd_z, self.ki_z = 2.5, 3.0, 1.5
        self._int_z = 0.0

    def reset(self) -> None:
        """Clear the vertical integrator."""
        self._int_z = 0.0

    def _vertical(self, vz_err: float, dt_s: float) -> float:
        self._int_z = min(max(self._int_z + vz_err * dt_s, -3.0), 3.0)
        return self.kd_z * vz_err + self.ki_z * self._int_z

    def position(
        self,
        target_ned_m: np.ndarray,
        vz_ff_m_s: float,
        pos_ned_m: np.ndarray,
        vel_ned_m_s: np.ndarray,
        yaw_rad: float,
        dt_s: float,
        hold_z: bool = True,
    ) -> tuple[np.ndarray, float]:
        """(q_wxyz, thrust) to reach target (3,) NED; vz_ff is a vertical speed feed-forward
        (down positive). With hold_z False only the vertical speed vz_ff is tracked."""
        e = np.asarray(target_ned_m, float) - pos_ned_m
        ax = self.kp_xy * e[0] - self.kd_xy * vel_ned_m_s[0]
        ay = self.kp_xy * e[1] - self.kd_xy * vel_ned_m_s[1]
        vz_target = vz_ff_m_s + (min(max(self.kp_z * e[2], -1.5), 1.5) if hold_z else 0.0)
        az = self._vertical(vz_target - vel_ned_m_s[2], dt_s)
        return attitude_from_accel(
            np.array([ax, ay, az]), yaw_rad, self.hover_throttle, self.tilt_max_rad
        )

    def climb_rate_thrust(
        self, climb_up_m_s: float, vel_ned_m_s: np.ndarray, tilt_cos: float, dt_s: float
    ) -> float:
        """Normalized thrust tracking an upward climb rate with the given attitude tilt cosine."""
        az = self._vertical(-climb_up_m_s - vel_ned_m_s[2], dt_s)
        thrust = self.hover_throttle * (GRAVITY_M_S2 - az) / GRAVITY_M_S2 / max(tilt_cos, 0.5)
        return min(max(thrust, 0.0), 1.0)
