"""Frame helpers: Euler <-> quaternion <-> rotation round trips (seeded random samples)."""

import math

import numpy as np
from repc_sim.frames import quat_from_euler, quat_to_euler, quat_to_rot
from repc_sim.position_control import attitude_from_accel, rot_to_quat
from repc_sim.rigid_body import GRAVITY_M_S2


def test_round_trips():
    rng = np.random.default_rng(5)
    for _ in range(200):
        roll, pitch, yaw = rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1)
        q = quat_from_euler(roll, pitch, yaw)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-12
        assert np.allclose(quat_to_euler(q), (roll, pitch, yaw), atol=1e-9)
        r = quat_to_rot(q)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) > 0
        q2 = rot_to_quat(r)
        assert np.allclose(q2, q if q[0] >= 0 else -q, atol=1e-9)


def test_body_x_is_forward_after_yaw_and_roll_tilts_thrust_east():
    r = quat_to_rot(quat_from_euler(0.0, 0.0, math.pi / 2))
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # yaw 90 deg: nose east
    r = quat_to_rot(quat_from_euler(math.radians(10), 0.0, 0.0))
    thrust_dir = r @ [0, 0, -1]  # thrust along -z body
    assert thrust_dir[1] > 0.17 and thrust_dir[2] < -0.98  # right roll pushes east


def test_attitude_from_accel_realizes_the_acceleration():
    q, thrust = attitude_from_accel(np.array([1.0, -0.5, -0.3]), 0.4, 0.6, math.radians(35))
    f = quat_to_rot(q) @ [0, 0, -1] * thrust / 0.6 * GRAVITY_M_S2  # specific force direction
    assert np.allclose(f + np.array([0, 0, GRAVITY_M_S2]), [1.0, -0.5, -0.3], atol=1e-9)
    assert abs(quat_to_euler(q)[2] - 0.4) < 0.05
