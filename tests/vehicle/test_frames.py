"""Quaternion utilities: round trips, orthonormality, analytic references."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.vehicle.frames import (
    euler_zyx_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_euler_zyx,
    quat_to_rotation_matrix,
    rotation_matrix_to_quat,
)

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(finite, finite, finite, finite).filter(
    lambda q: math.sqrt(sum(c * c for c in q)) > 1e-3
)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


def _same_rotation(p, q, tol=1e-12):
    return min(np.max(np.abs(p - q)), np.max(np.abs(p + q))) < tol


def test_analytic_rotations():
    # 90 deg yaw: body x (forward) points east.
    q = euler_zyx_to_quat(math.pi / 2, 0.0, 0.0)
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0, 0, math.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(quat_rotate(q, [1.0, 0, 0]), [0, 1, 0], atol=1e-15)
    # Positive pitch (nose up, FRD): body x gets a negative down component.
    r = quat_to_rotation_matrix(euler_zyx_to_quat(0.0, 0.3, 0.0))
    np.testing.assert_allclose(r[:, 0], [math.cos(0.3), 0, -math.sin(0.3)], atol=1e-15)
    # Positive roll (right wing down): body y gets a positive down component.
    r = quat_to_rotation_matrix(euler_zyx_to_quat(0.0, 0.0, 0.2))
    np.testing.assert_allclose(r[:, 1], [0, math.cos(0.2), math.sin(0.2)], atol=1e-15)


def test_normalize_rejects_zero_and_nan():
    with pytest.raises(ValueError, match="norm"):
        quat_normalize(np.zeros(4))
    with pytest.raises(ValueError, match="norm"):
        quat_normalize(np.array([np.nan, 0, 0, 1.0]))
    np.testing.assert_allclose(quat_normalize(np.array([-2.0, 0, 0, 0])), [1, 0, 0, 0])


@settings(max_examples=200, deadline=None)
@given(quats)
def test_rotation_matrix_round_trip_and_orthonormal(q):
    q = quat_normalize(np.array(q))
    r = quat_to_rotation_matrix(q)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(r) - 1.0) < 1e-12
    q2 = rotation_matrix_to_quat(r)
    assert _same_rotation(q, q2)
    assert q2[0] >= 0.0


@settings(max_examples=200, deadline=None)
@given(quats, quats)
def test_multiply_is_matrix_composition(p, q):
    p, q = quat_normalize(np.array(p)), quat_normalize(np.array(q))
    np.testing.assert_allclose(
        quat_to_rotation_matrix(quat_multiply(p, q)),
        quat_to_rotation_matrix(p) @ quat_to_rotation_matrix(q),
        atol=1e-12,
    )
    ident = quat_multiply(q, quat_conjugate(q))
    np.testing.assert_allclose(ident, [1, 0, 0, 0], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-1.5, 1.5), angle)
def test_euler_round_trip(yaw, pitch, roll):
    yaw2, pitch2, roll2 = quat_to_euler_zyx(euler_zyx_to_quat(yaw, pitch, roll))
    # Compare angles modulo 2 pi.
    for a, b in ((yaw, yaw2), (pitch, pitch2), (roll, roll2)):
        assert abs(math.remainder(a - b, 2 * math.pi)) < 1e-9


def test_euler_matches_matrix_product():
    rng = np.random.default_rng(7)
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        cz, sz, cy, sy, cx, sx = (
            math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch),
            math.cos(roll), math.sin(roll),
        )  # fmt: skip
        rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        np.testing.assert_allclose(
            quat_to_rotation_matrix(euler_zyx_to_quat(yaw, pitch, roll)), rz @ ry @ rx, atol=1e-12
        )


@pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
def test_euler_gimbal_lock_keeps_rotation(pitch):
    q = euler_zyx_to_quat(0.7, pitch, 0.2)
    yaw2, pitch2, roll2 = quat_to_euler_zyx(q)
    assert roll2 == 0.0
    assert abs(pitch2 - pitch) < 1e-6
    np.testing.assert_allclose(
        quat_to_rotation_matrix(euler_zyx_to_quat(yaw2, pitch2, roll2)),
        quat_to_rotation_matrix(q),
        atol=1e-6,
    )
