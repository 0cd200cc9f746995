"""Builders of the autopilot's outgoing telemetry messages from the world state.

Frames: ODOMETRY frame_id = MAV_FRAME_LOCAL_NED (pose in local NED, origin at the start point on
the ground) and child_frame_id = MAV_FRAME_LOCAL_NED: the velocity and its covariance are in
NED (not body). pose_covariance / velocity_covariance are the upper triangles (row-major, 21) of
the 6x6 [x, y, z, roll, pitch, yaw] and [vx, vy, vz, p, q, r] covariances; the estimator's p-v
cross terms cannot be carried by ODOMETRY (they are in LOCAL_POSITION_NED_COV). With
``diagonal_only`` only the diagonal is filled and the rest is NaN, as PX4 does.

:func:`vo_odometry` is the position source's own ODOMETRY (what a VIO / motion-capture bridge
sends, component 197): the measurement itself with its measurement covariance and quality;
:func:`vo_vision` the same measurement as VISION_POSITION_ESTIMATE (+ VISION_SPEED_ESTIMATE),
what ArduPilot VIO bridges send; :func:`vo_heartbeat` the source's own HEARTBEAT.
"""

from __future__ import annotations

import math

import numpy as np

from repc_sim.frames import quat_to_euler
from repc_sim.mav import mavlink
from repc_sim.world import World

ATT_VAR_RAD2 = math.radians(0.5) ** 2  # reported attitude variance (attitude from the AHRS)
RATE_VAR_RAD2_S2 = math.radians(0.5) ** 2
MAV_TYPE = {
    4: mavlink.MAV_TYPE_QUADROTOR,
    6: mavlink.MAV_TYPE_HEXAROTOR,
    8: mavlink.MAV_TYPE_OCTOROTOR,
}


_TRIU: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def upper_triangle(m: np.ndarray, diagonal_only: bool) -> list[float]:
    """Row-major upper triangle of a square (n, n) matrix as a list of n(n+1)/2 floats
    (off-diagonal entries NaN when ``diagonal_only``)."""
    n = m.shape[0]
    if n not in _TRIU:
        rows, cols = np.triu_indices(n)
        _TRIU[n] = (rows, cols, rows != cols)
    rows, cols, off = _TRIU[n]
    vals = m[rows, cols]
    if diagonal_only:
        vals = np.where(off, np.nan, vals)
    return vals.tolist()


def _cov6(block3: np.ndarray, tail_var: float) -> np.ndarray:
    c = np.zeros((6, 6))
    c[:3, :3] = block3
    c[3, 3] = c[4, 4] = c[5, 5] = tail_var
    return c


def time_usec(world: World) -> int:
    return round(world.t_s * 1e6)


def time_boot_ms(world: World) -> int:
    return round(world.t_s * 1e3)


def heartbeat(mav, world: World):
    ap = world.autopilot
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if ap.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if ap.behaviour in ("offboard", "guided_nogps", "hold", "land", "takeoff"):
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    state = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
    vtype = MAV_TYPE.get(world.vehicle.rotor_count, mavlink.MAV_TYPE_GENERIC)
    return mav.heartbeat_encode(
        vtype, world.flavour.mav_autopilot, base, ap.mode.custom_mode, state
    )


def sys_status(mav, world: World):
    sensors = (
        mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    )
    return mav.sys_status_encode(sensors, sensors, sensors, 200, 16000, 500, 100, 0, 0, 0, 0, 0, 0)


def extended_sys_state(mav, world: World):
    ap = world.autopilot
    if world.body.landed:
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND
    elif ap.behaviour == "land":
        landed = mavlink.MAV_LANDED_STATE_LANDING
    elif ap.behaviour == "takeoff":
        landed = mavlink.MAV_LANDED_STATE_TAKEOFF
    else:
        landed = mavlink.MAV_LANDED_STATE_IN_AIR
    return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


def attitude_quaternion(mav, world: World):
    q = world.body.q_wxyz
    w = world.body.omega_frd_rad_s
    return mav.attitude_quaternion_encode(time_boot_ms(world), *map(float, q), *map(float, w))


def local_position_ned(mav, world: World):
    p = world.estimator.pos_ned_m
    v = world.estimator.vel_ned_m_s
    return mav.local_position_ned_encode(time_boot_ms(world), *map(float, p), *map(float, v))


def local_position_ned_cov(mav, world: World):
    est = world.estimator
    c = np.full((9, 9), 0.0)
    c[:6, :6] = est.cov_pv
    var_a = world.scenario.sensors.imu.accel_noise_m_s2**2
    c[6, 6] = c[7, 7] = c[8, 8] = var_a
    a = world.accel_meas_ned_m_s2 - est.accel_bias_ned_m_s2
    return mav.local_position_ned_cov_encode(
        time_usec(world),
        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        *map(float, est.pos_ned_m),
        *map(float, est.vel_ned_m_s),
        *map(float, a),
        upper_triangle(c, False)[:45],
    )


def odometry(mav, world: World, diagonal_only: bool):
    est = world.estimator
    cov = est.cov_pv
    pose = upper_triangle(_cov6(cov[:3, :3], ATT_VAR_RAD2), diagonal_only)
    vel = upper_triangle(_cov6(cov[3:, 3:], RATE_VAR_RAD2_S2), diagonal_only)
    return mav.odometry_encode(
        time_usec(world),
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_LOCAL_NED,
        *map(float, est.pos_ned_m),
        [float(x) for x in world.body.q_wxyz],
        *map(float, est.vel_ned_m_s),
        *map(float, world.body.omega_frd_rad_s),
        pose,
        vel,
        0,
        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        int(world.last_meas.quality),
    )


VO_COMPONENT_ID = mavlink.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY  # 197
VO_ESTIMATOR_TYPE = {
    "mocap": mavlink.MAV_ESTIMATOR_TYPE_MOCAP,  # 6
    "vo": mavlink.MAV_ESTIMATOR_TYPE_VIO,  # 3
}
_DIAG6 = [i for i, (r, c) in enumerate(zip(*np.triu_indices(6))) if r == c]  # 0 6 11 15 18 20
_NAN3 = (math.nan, math.nan, math.nan)
_NAN21 = [math.nan] * 21  # "unknown" covariance (NaN in the first element; all NaN here)


def _diag21(v0: float, v1: float, v2: float, tail_var: float) -> list[float]:
    """upper_triangle(diag(v0, v1, v2, tail, tail, tail)) without the 6x6 detour."""
    out = [0.0] * 21
    for i, v in zip(_DIAG6, (v0, v1, v2, tail_var, tail_var, tail_var)):
        out[i] = v
    return out


def _meas_usec(world: World) -> int:
    """The newest measurement's time on the boot clock (the ``time_usec`` of its step)."""
    return round(world.last_meas_step * world.dt_s * 1e6)


def vo_odometry(mav, world: World):
    """The position source's ODOMETRY of its newest measurement (``world.last_meas``), taken
    at step ``world.last_meas_step``: measured position (and velocity for VO; NaN for mocap),
    the true attitude, diag(measurement variance) covariances (attitude / rate entries as the
    autopilot's), the source's quality. Build it in the step of the measurement."""
    meas = world.last_meas
    z = meas.z.tolist()
    var = meas.var.tolist()
    pose = _diag21(var[0], var[1], var[2], ATT_VAR_RAD2)
    if len(z) >= 6:
        vel, vel_cov = z[3:6], _diag21(var[3], var[4], var[5], RATE_VAR_RAD2_S2)
    else:
        vel, vel_cov = _NAN3, _NAN21
    return mav.odometry_encode(
        _meas_usec(world),
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_LOCAL_NED,
        z[0],
        z[1],
        z[2],
        world.body.q_wxyz.tolist(),
        *vel,
        *_NAN3,
        pose,
        vel_cov,
        0,
        VO_ESTIMATOR_TYPE[world.scenario.sensors.source],
        int(meas.quality),
    )


def vo_vision(mav, world: World) -> tuple:
    """The same measurement as :func:`vo_odometry`, the ArduPilot VIO way: a
    VISION_POSITION_ESTIMATE (measured position, the true attitude as ZYX Euler angles
    ``frames.quat_to_euler`` (roll, pitch, yaw; rad, body FRD -> NED), covariance = upper
    triangle of diag(var_x, var_y, var_z, ATT_VAR_RAD2 x 3)) and, when the source measures
    velocity (VO; not mocap), a VISION_SPEED_ESTIMATE (measured NED velocity, covariance =
    row-major 3x3 diag(var_vx, var_vy, var_vz)); both stamped with the measurement's time,
    reset_counter 0. Build them in the step of the measurement."""
    meas = world.last_meas
    z = meas.z.tolist()
    var = meas.var.tolist()
    usec = _meas_usec(world)
    pos = mav.vision_position_estimate_encode(
        usec,
        z[0],
        z[1],
        z[2],
        *quat_to_euler(world.body.q_wxyz.tolist()),
        _diag21(var[0], var[1], var[2], ATT_VAR_RAD2),
        0,
    )
    if len(z) < 6:
        return (pos,)
    cov9 = [var[3], 0.0, 0.0, 0.0, var[4], 0.0, 0.0, 0.0, var[5]]
    return pos, mav.vision_speed_estimate_encode(usec, z[3], z[4], z[5], cov9, 0)


VO_REPORTS = {"odometry": lambda mav, world: (vo_odometry(mav, world),), "vision": vo_vision}


def vo_heartbeat(mav):
    """The position source's HEARTBEAT: an onboard component, not an autopilot
    (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, base/custom mode 0, ACTIVE)."""
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink.MAV_AUTOPILOT_INVALID,
        0,
        0,
        mavlink.MAV_STATE_ACTIVE,
    )


EKF_GATE_VEL_M_S = 0.5
EKF_GATE_POS_M = 0.5


def ekf_status_report(mav, world: World):
    """ArduPilot-style normalized variances: sqrt(variance) / gate (1.0 = at the gate)."""
    cov = world.estimator.cov_pv
    flags = (
        mavlink.EKF_ATTITUDE
        | mavlink.EKF_VELOCITY_HORIZ
        | mavlink.EKF_VELOCITY_VERT
        | mavlink.EKF_POS_HORIZ_REL
        | mavlink.EKF_POS_VERT_ABS
        | mavlink.EKF_PRED_POS_HORIZ_REL
    )
    vel = math.sqrt(max(cov[3, 3], cov[4, 4], cov[5, 5])) / EKF_GATE_VEL_M_S
    ph = math.sqrt(max(cov[0, 0], cov[1, 1])) / EKF_GATE_POS_M
    pv = math.sqrt(cov[2, 2]) / EKF_GATE_POS_M
    return mav.ekf_status_report_encode(flags, vel, ph, pv, 0.0, 0.0, 0.0)


def autopilot_version(mav, world: World):
    caps = (
        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    )
    sw = (
        (1 << 24) | (14 << 16) | 255 if world.flavour.name == "px4" else (4 << 24) | (5 << 16) | 255
    )
    return mav.autopilot_version_encode(caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)
