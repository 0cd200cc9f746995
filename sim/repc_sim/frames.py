"""Quaternion and rotation helpers. Convention: q_wxyz (Hamilton), rotating body FRD -> world NED.

All functions take and return plain numpy float arrays; shapes are given per function.
"""

from __future__ import annotations

import math

import numpy as np


def quat_to_rot(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix body->world of a unit quaternion.

    Parameters
    ----------
    q_wxyz : (4,) unit quaternion.

    Returns
    -------
    (3, 3) matrix R with v_world = R @ v_body.
    """
    w, x, y, z = q_wxyz
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_mul(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of two (4,) quaternions, returns (4,)."""
    aw, ax, ay, az = a_wxyz
    bw, bx, by, bz = b_wxyz
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion), (4,) -> (4,)."""
    return np.array([q_wxyz[0], -q_wxyz[1], -q_wxyz[2], -q_wxyz[3]])


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """(4,) q_wxyz from ZYX Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q_wxyz: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll_rad, pitch_rad, yaw_rad) of a (4,) unit quaternion."""
    w, x, y, z = q_wxyz
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_integrate(q_wxyz: np.ndarray, omega_frd_rad_s: np.ndarray, dt_s: float) -> np.ndarray:
    """Advance q by the body rate omega over dt (exact for constant omega), returns unit (4,)."""
    wx, wy, wz = omega_frd_rad_s
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)
    if rate < 1e-12:
        return q_wxyz
    half = 0.5 * rate * dt_s
    s = math.sin(half) / rate
    dq = np.array([math.cos(half), wx * s, wy * s, wz * s])
    q = quat_mul(q_wxyz, dq)
    return q / math.sqrt(float(q @ q))


def yaw_only(q_wxyz: np.ndarray) -> np.ndarray:
    """(4,) quaternion with the yaw of q and zero roll/pitch (a vehicle resting level)."""
    return quat_from_euler(0.0, 0.0, quat_to_euler(q_wxyz)[2])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two (3,) vectors (np.cross is ~50x slower for one pair)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
