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
