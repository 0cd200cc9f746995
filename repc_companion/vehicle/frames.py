"""Quaternion and rotation utilities, Hamilton convention, scalar first ``q_wxyz``.

A quaternion ``q_wxyz`` (shape (4,)) represents the rotation taking body-frame vectors to the
world frame: ``v_world = R(q) @ v_body``. In this package the body frame is FRD and the world
frame is NED. Euler angles are the aerospace ZYX sequence: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
"""

from __future__ import annotations

import math

import numpy as np

_EPS_NORM = 1e-12


def _as_quat(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float)
    if q.shape != (4,):
        raise ValueError(f"q_wxyz must have shape (4,), got {q.shape}")
    return q


def quat_normalize(q_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion with non-negative scalar part.

    Parameters
    ----------
    q_wxyz : ndarray, shape (4,)

    Returns
    -------
    ndarray, shape (4,)
        ``q / |q|``, sign-flipped so that ``w >= 0`` (q and -q are the same rotation).

    Raises
    ------
    ValueError
        If the norm is (near) zero or not finite.
    """
    q = _as_quat(q_wxyz)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm < _EPS_NORM:
        raise ValueError(f"q_wxyz cannot be normalized: norm={norm!r}")
    q = q / norm
    return -q if q[0] < 0.0 else q


def quat_multiply(p_wxyz: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (apply q first, then p). Shapes (4,), (4,) -> (4,)."""
    pw, px, py, pz = _as_quat(p_wxyz)
    qw, qx, qy, qz = _as_quat(q_wxyz)
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quat_conjugate(q_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)``; the inverse rotation for a unit quaternion. (4,) -> (4,)."""
    q = _as_quat(q_wxyz)
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_rotation_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (body -> world) of a quaternion (normalized first). (4,) -> (3, 3)."""
    w, x, y, z = quat_normalize(q_wxyz)
    return np.array(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


def rotation_matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (``w >= 0``) of a rotation matrix (body -> world), Shepperd's method.

    Parameters
    ----------
    rot : ndarray, shape (3, 3)
        A proper rotation matrix (orthonormal, det +1). Small numerical deviations are
        tolerated; the result is normalized.

    Returns
    -------
    ndarray, shape (4,)
    """
    r = np.asarray(rot, dtype=float)
    if r.shape != (3, 3):
        raise ValueError(f"rot must have shape (3, 3), got {r.shape}")
    return np.array(rotation_rows_to_quat(r.tolist()))


def rotation_rows_to_quat(r) -> list[float]:
    """``rotation_matrix_to_quat`` on plain floats: ``r`` 3 rows of 3 floats; the unit
    quaternion (``w >= 0``) as 4 floats. Raises ValueError when it cannot be normalized."""
    trace = r[0][0] + r[1][1] + r[2][2]
    # Pick the largest of 4w^2, 4x^2, 4y^2, 4z^2 as the pivot for numerical stability
    # (the first of equal ones, as numpy's argmax; NaN input ends in the norm's error).
    k = 0
    if trace == trace:
        best = trace
        for i, p in ((1, r[0][0]), (2, r[1][1]), (3, r[2][2])):
            if p > best:
                k, best = i, p
    if k == 0:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        q = [0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(max(1.0 + r[0][0] - r[1][1] - r[2][2], 0.0))
        q = [(r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(max(1.0 + r[1][1] - r[0][0] - r[2][2], 0.0))
        q = [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 + r[2][2] - r[0][0] - r[1][1], 0.0))
        q = [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not math.isfinite(norm) or norm < _EPS_NORM:
        raise ValueError(f"q_wxyz cannot be normalized: norm={norm!r}")
    f = -1.0 / norm if q[0] < 0.0 else 1.0 / norm
    return [q[0] * f, q[1] * f, q[2] * f, q[3] * f]


def euler_zyx_to_quat(yaw_rad: float, pitch_rad: float, roll_rad: float) -> np.ndarray:
    """Quaternion of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``. Returns shape (4,), ``w >= 0``."""
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    q = np.array(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ]
    )
    return quat_normalize(q)


def quat_to_euler_zyx(q_wxyz: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles ``(yaw_rad, pitch_rad, roll_rad)`` of a quaternion.

    yaw and roll in (-pi, pi], pitch in [-pi/2, pi/2]. At gimbal lock (|pitch| = pi/2) the
    split between yaw and roll is arbitrary; roll is then reported as 0.
    """
    w, x, y, z = quat_normalize(q_wxyz)
    sin_pitch = 2.0 * (w * y - x * z)
    sin_pitch = min(1.0, max(-1.0, sin_pitch))
    pitch = math.asin(sin_pitch)
    if abs(sin_pitch) > 1.0 - 1e-12:
        # Gimbal lock: only yaw -/+ roll is observable; put it all in yaw.
        yaw = -2.0 * math.atan2(x, w) * math.copysign(1.0, sin_pitch)
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        return yaw, pitch, 0.0
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return yaw, pitch, roll


def quat_rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate a vector from body to world: ``R(q) @ v``. Shapes (4,), (3,) -> (3,)."""
    return quat_to_rotation_matrix(q_wxyz) @ np.asarray(v, dtype=float)
