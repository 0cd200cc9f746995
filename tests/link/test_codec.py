import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.link.covariance import pack_upper_triangle

from ._wire import through_wire

NAN = math.nan
f32 = st.floats(-1e4, 1e4, allow_nan=False, width=32)
unit = st.floats(-1, 1, allow_nan=False, width=32)


def _f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def _quat(draw_vals):
    q = np.array(draw_vals, dtype=np.float64)
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0, 0, 0])
    return q / np.linalg.norm(q)


def _yaw_quat(psi):
    return np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])


def _odom_msg(pos, q, vel, child=mavlink.MAV_FRAME_LOCAL_NED, pose_cov=None, vel_cov=None,
              quality=80, reset=3, time_usec=123456789):
    pose_cov = pose_cov if pose_cov is not None else [NAN] * 21
    vel_cov = vel_cov if vel_cov is not None else [NAN] * 21
    return mavlink.MAVLink_odometry_message(
        time_usec, mavlink.MAV_FRAME_LOCAL_NED, child, *pos, list(q), *vel, 0.1, -0.2, 0.3,
        pose_cov, vel_cov, reset, mavlink.MAV_ESTIMATOR_TYPE_VIO, quality,
    )


@settings(max_examples=60, deadline=None)
@given(st.lists(f32, min_size=3, max_size=3), st.lists(unit, min_size=4, max_size=4),
       st.lists(f32, min_size=3, max_size=3), st.integers(-1, 100), st.integers(0, 255),
       st.integers(0, 2**63), st.lists(st.floats(0.0078125, 8.0, width=32), min_size=6, max_size=6))
def test_odometry_round_trip_local_ned(pos, qv, vel, quality, reset, t_us, var):
    q = _quat(qv)
    diag = np.full((6, 6), NAN)
    np.fill_diagonal(diag, var)
    msg = through_wire(_odom_msg(pos, q, vel, pose_cov=pack_upper_triangle(diag),
                                 quality=quality, reset=reset, time_usec=t_us),
                       src_system=7, src_component=1)
    od = codec.decode(msg)
    assert isinstance(od, codec.Odometry)
    assert (od.time_usec, od.quality_pct, od.reset_counter) == (t_us, quality, reset)
    assert (od.src_system, od.src_component) == (7, 1)
    assert od.pos_ned_m.shape == (3,) and od.q_wxyz.shape == (4,)
    np.testing.assert_allclose(od.pos_ned_m, _f32(pos))
    np.testing.assert_allclose(od.vel_ned_m_s, _f32(vel))
    np.testing.assert_allclose(od.q_wxyz, _f32(q), atol=1e-6)
    np.testing.assert_allclose(od.rates_frd_rad_s, _f32([0.1, -0.2, 0.3]))
    assert od.pose_cov.shape == (6, 6) and od.pose_cov_info.usable
    assert not od.pose_cov_info.full  # PX4 style: NaN off-diagonals
    np.testing.assert_allclose(np.diag(od.pose_cov), _f32(var))
    assert od.vel_cov is None and not od.vel_cov_info.known
    assert not od.pos_ned_m.flags.writeable


@pytest.mark.parametrize("child", [mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_NED])
def test_odometry_body_velocity_is_rotated_to_ned(child):
    """BODY_FRD, and the retired BODY_NED: MAVLink defines it as BODY_FRD for velocities
    (older bridges send it; PX4 reads both as body FRD)."""
    # yaw 90 deg: body forward = NED east.
    q = _yaw_quat(math.pi / 2)
    cov = np.full((6, 6), NAN)
    np.fill_diagonal(cov, [0.01, 0.04, 0.09, 1, 1, 1])
    msg = through_wire(_odom_msg([1, 2, -3], q, [2.0, 0.0, 0.5], child=child,
                                 vel_cov=pack_upper_triangle(cov)))
    od = codec.decode(msg)
    np.testing.assert_allclose(od.vel_ned_m_s, [0.0, 2.0, 0.5], atol=1e-6)
    # variances swap between north and east
    np.testing.assert_allclose(np.diag(od.vel_cov)[:3], [0.04, 0.01, 0.09], rtol=1e-6)
    assert od.child_frame_id == child


@settings(max_examples=40, deadline=None)
@given(st.lists(unit, min_size=4, max_size=4), st.lists(f32, min_size=3, max_size=3))
def test_odometry_body_velocity_preserves_speed(qv, vel):
    q = _quat(qv)
    od = codec.decode(through_wire(_odom_msg([0, 0, 0], q, vel, child=mavlink.MAV_FRAME_BODY_FRD)))
    np.testing.assert_allclose(np.linalg.norm(od.vel_ned_m_s), np.linalg.norm(_f32(vel)),
                               rtol=1e-5, atol=1e-3)


def test_odometry_unknown_attitude_gives_nan_ned_velocity_for_body_frame():
    msg = _odom_msg([0, 0, 0], [NAN, NAN, NAN, NAN], [1, 0, 0], child=mavlink.MAV_FRAME_BODY_FRD)
    od = codec.decode(through_wire(msg))
    assert np.all(np.isnan(od.vel_ned_m_s)) and np.all(np.isnan(od.q_wxyz))


def test_odometry_unsupported_frame_raises_decode_error():
    msg = mavlink.MAVLink_odometry_message(
        1, mavlink.MAV_FRAME_LOCAL_FLU, mavlink.MAV_FRAME_BODY_FRD, 0, 0, 0, [1, 0, 0, 0],
        0, 0, 0, 0, 0, 0, [NAN] * 21, [NAN] * 21, 0, 0, 100)
    with pytest.raises(codec.DecodeError):
        codec.decode(through_wire(msg))


@pytest.mark.parametrize("frame", codec.LEGACY_NED_FRAMES)
def test_odometry_legacy_ned_frames_are_local_ned(frame):
    """MOCAP_NED / VISION_NED / ESTIM_NED (retired; older VIO bridges send them): the pose and
    a velocity in the same frame read as local NED."""
    msg = mavlink.MAVLink_odometry_message(
        9, frame, frame, 1.0, -2.0, -3.0, [1, 0, 0, 0], 0.5, 0.25, -0.125, 0, 0, 0,
        [0.01] + [0.0] * 20, [NAN] * 21, 2, mavlink.MAV_ESTIMATOR_TYPE_VIO, 90)
    od = codec.decode(through_wire(msg))
    assert (od.frame_id, od.child_frame_id) == (frame, frame)
    np.testing.assert_array_equal(od.pos_ned_m, [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(od.vel_ned_m_s, [0.5, 0.25, -0.125])


@pytest.mark.parametrize("frame_id, child", [(17, 1), (1, 15)])
def test_odometry_legacy_enu_frames_are_refused_by_name(frame_id, child):
    msg = mavlink.MAVLink_odometry_message(
        9, frame_id, child, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [NAN] * 21, [NAN] * 21,
        0, 0, 100)
    with pytest.raises(codec.DecodeError, match="ENU frame"):
        codec.decode(through_wire(msg))


def test_vision_messages_round_trip():
    pose = np.full((6, 6), NAN)
    np.fill_diagonal(pose, [4e-4, 9e-4, 1e-4, 1e-3, 1e-3, 2e-3])
    vp = codec.decode(through_wire(mavlink.MAVLink_vision_position_estimate_message(
        1234, 1.0, 2.0, -3.0, 0.1, -0.2, 1.5, pack_upper_triangle(pose), 7),
        src_system=1, src_component=197))
    assert isinstance(vp, codec.VisionPositionEstimate)
    assert (vp.usec, vp.reset_counter, vp.src_component) == (1234, 7, 197)
    np.testing.assert_allclose(vp.pos_ned_m, [1.0, 2.0, -3.0])
    np.testing.assert_allclose(vp.rpy_rad, _f32([0.1, -0.2, 1.5]))
    assert vp.pose_cov_info.usable
    np.testing.assert_allclose(np.diag(vp.pose_cov), _f32(np.diag(pose)))
    rows = [0.04, 0.01, 0.0, 0.01, 0.09, 0.0, 0.0, 0.0, 0.16]   # row-major, symmetric
    vs = codec.decode(through_wire(mavlink.MAVLink_vision_speed_estimate_message(
        1234, 0.5, -0.5, 0.1, rows, 7), src_system=1, src_component=197))
    assert isinstance(vs, codec.VisionSpeedEstimate) and vs.vel_cov.shape == (3, 3)
    np.testing.assert_allclose(vs.vel_cov, _f32(rows).reshape(3, 3))
    unknown = codec.decode(through_wire(mavlink.MAVLink_vision_speed_estimate_message(
        1, 0, 0, 0, [NAN] * 9, 0)))
    assert unknown.vel_cov is None and not unknown.vel_cov_info.known


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(f32, min_size=3, max_size=3),
       st.lists(f32, min_size=3, max_size=3), st.integers(1, 255))
def test_local_position_ned_round_trip(t_ms, pos, vel, sysid):
    msg = mavlink.MAVLink_local_position_ned_message(t_ms, *pos, *vel)
    d = codec.decode(through_wire(msg, src_system=sysid, src_component=1))
    assert isinstance(d, codec.LocalPositionNed)
    assert d.time_boot_ms == t_ms and d.time_usec == t_ms * 1000
    assert (d.src_system, d.src_component) == (sysid, 1)
    assert d.pos_ned_m.shape == (3,) and d.vel_ned_m_s.shape == (3,)
    np.testing.assert_allclose(d.pos_ned_m, _f32(pos))
    np.testing.assert_allclose(d.vel_ned_m_s, _f32(vel))
    assert not d.pos_ned_m.flags.writeable and not d.vel_ned_m_s.flags.writeable


def test_local_position_ned_keeps_nan_fields():
    msg = mavlink.MAVLink_local_position_ned_message(1500, 1.0, NAN, -2.0, NAN, 0.5, NAN)
    d = codec.decode(through_wire(msg))
    assert d.time_usec == 1_500_000
    assert d.pos_ned_m[0] == 1.0 and math.isnan(d.pos_ned_m[1]) and d.pos_ned_m[2] == -2.0
    assert math.isnan(d.vel_ned_m_s[0]) and d.vel_ned_m_s[1] == 0.5
    assert math.isnan(d.vel_ned_m_s[2])
    assert "LOCAL_POSITION_NED" in codec.CONSUMED_TYPES


def test_local_position_ned_cov_9x9():
    a = np.arange(81, dtype=float).reshape(9, 9) / 100.0
    cov = a @ a.T + np.eye(9)
    msg = mavlink.MAVLink_local_position_ned_cov_message(
        55, mavlink.MAV_ESTIMATOR_TYPE_VIO, 1, 2, 3, 4, 5, 6, 7, 8, 9, pack_upper_triangle(cov))
    d = codec.decode(through_wire(msg))
    assert isinstance(d, codec.LocalPositionNedCov)
    np.testing.assert_allclose(d.acc_ned_m_s2, [7, 8, 9])
    assert d.cov.shape == (9, 9) and d.cov_info.usable and d.cov_info.full
    np.testing.assert_allclose(d.cov, cov, rtol=1e-6)
    msg2 = mavlink.MAVLink_local_position_ned_cov_message(
        55, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, [NAN] * 45)
    d2 = codec.decode(through_wire(msg2))
    assert d2.cov is None and "unknown" in d2.cov_info.reason


def test_attitude_quaternion_and_ekf_status():
    q = _yaw_quat(0.3)
    msg = mavlink.MAVLink_attitude_quaternion_message(1000, *q, 0.1, 0.2, 0.3, [0, 0, 0, 0])
    d = codec.decode(through_wire(msg))
    np.testing.assert_allclose(d.q_wxyz, q, atol=1e-7)
    assert d.time_boot_ms == 1000
    flags = codec.EKF_ATTITUDE | codec.EKF_VELOCITY_HORIZ | codec.EKF_VELOCITY_VERT \
        | codec.EKF_POS_HORIZ_REL
    e = codec.decode(through_wire(
        mavlink.MAVLink_ekf_status_report_message(flags, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)))
    assert isinstance(e, codec.EkfStatusReport)
    assert e.velocity_ok and e.position_rel_ok and e.flags == flags
    assert e.pos_vert_variance == pytest.approx(0.3)
    e2 = codec.decode(through_wire(mavlink.MAVLink_ekf_status_report_message(
        flags | codec.EKF_CONST_POS_MODE, 0, 0, 0, 0, 0, 0)))
    assert e2.velocity_ok and not e2.position_rel_ok


@pytest.mark.parametrize(("autopilot", "custom_mode", "flavour", "name", "offboard"), [
    (mavlink.MAV_AUTOPILOT_PX4, 6 << 16, "px4", "OFFBOARD", True),
    (mavlink.MAV_AUTOPILOT_PX4, (4 << 16) | (3 << 24), "px4", "AUTO.LOITER", False),
    (mavlink.MAV_AUTOPILOT_PX4, 3 << 16, "px4", "POSCTL", False),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 20, "ardupilot", "GUIDED_NOGPS", True),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 2, "ardupilot", "ALT_HOLD", False),
    (mavlink.MAV_AUTOPILOT_GENERIC, 6 << 16, "other", "", False),
])
def test_heartbeat_mode_decoding(autopilot, custom_mode, flavour, name, offboard):
    msg = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, autopilot,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
        custom_mode, mavlink.MAV_STATE_ACTIVE, 3)
    hb = codec.decode(through_wire(msg, src_system=3, src_component=1))
    assert (hb.flavour, hb.mode_name, hb.in_offboard) == (flavour, name, offboard)
    assert hb.armed and hb.is_autopilot and hb.src_system == 3


def test_companion_heartbeat_encoding():
    hb = codec.decode(through_wire(codec.encode_heartbeat(), src_system=1, src_component=191))
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert hb.src_component == codec.COMPANION_COMPONENT_ID == 191
    assert not hb.is_autopilot and hb.flavour == "other"


@settings(max_examples=60, deadline=None)
@given(st.lists(unit, min_size=4, max_size=4), st.floats(-0.5, 1.5, allow_nan=False),
       st.integers(1, 255), st.integers(0, 2**32 - 1))
def test_set_attitude_target_round_trip(qv, thrust, target, t_ms):
    q = _quat(qv)
    msg = codec.encode_set_attitude_target(q, thrust, target_system=target, time_boot_ms=t_ms)
    d = codec.decode(through_wire(msg, src_component=191))
    assert isinstance(d, codec.AttitudeTarget)
    assert d.type_mask == codec.DEFAULT_ATTITUDE_TYPE_MASK == 7
    assert (d.target_system, d.target_component, d.time_boot_ms) == (target, 1, t_ms)
    np.testing.assert_allclose(d.q_wxyz, _f32(q), atol=1e-6)
    assert d.thrust_norm == pytest.approx(min(1.0, max(0.0, thrust)), abs=1e-6)


@pytest.mark.parametrize("bad", [
    dict(q_wxyz=[0, 0, 0, 0], thrust_norm=0.5),
    dict(q_wxyz=[NAN, 0, 0, 1], thrust_norm=0.5),
    dict(q_wxyz=[1, 0, 0, 0], thrust_norm=NAN),
    dict(q_wxyz=[1, 0, 0], thrust_norm=0.5),
    dict(q_wxyz=[1, 0, 0, 0], thrust_norm=0.5, type_mask=7 | codec.TYPE_MASK_THRUST_BODY_SET),
])
def test_set_attitude_target_refuses_bad_input(bad):
    with pytest.raises(ValueError):
        codec.encode_set_attitude_target(target_system=1, **bad)


@pytest.mark.parametrize(("cmd", "command", "params"), [
    (codec.cmd_arm(True), 400, (1, 0)),
    (codec.cmd_arm(False, force=True), 400, (0, 21196)),
    (codec.cmd_px4_offboard(), 176, (1, 6, 0)),
    (codec.cmd_offboard("px4"), 176, (1, 6, 0)),
    (codec.cmd_ardupilot_guided_nogps(), 176, (1, 20)),
    (codec.cmd_offboard("ardupilot"), 176, (1, 20)),
    (codec.cmd_set_message_interval(331, 50), 511, (331, 20000)),
    (codec.cmd_set_message_interval(331, 0), 511, (331, -1)),
    (codec.cmd_hold("px4"), 176, (1, 4, 3)),
    (codec.cmd_hold("ardupilot"), 176, (1, 2)),
])
def test_command_long_round_trip(cmd, command, params):
    command_id, p = cmd
    msg = codec.encode_command_long(9, command_id, p, confirmation=2)
    d = codec.decode(through_wire(msg, src_component=191))
    assert isinstance(d, codec.CommandLong)
    assert (d.target_system, d.target_component, d.command, d.confirmation) == (9, 1, command, 2)
    expect = list(params) + [0.0] * (7 - len(params))
    assert list(d.params) == pytest.approx(expect)


def test_land_uses_nan_for_current_position():
    command_id, p = codec.cmd_land()
    d = codec.decode(through_wire(codec.encode_command_long(1, command_id, p)))
    assert d.command == mavlink.MAV_CMD_NAV_LAND and all(math.isnan(v) for v in d.params[3:])


def test_command_ack_and_unconsumed_types():
    ack = codec.decode(through_wire(mavlink.MAVLink_command_ack_message(176, 4, 0, 0, 1, 191)))
    assert ack.command == 176 and not ack.accepted and ack.result_name == "MAV_RESULT_FAILED"
    ok = codec.decode(through_wire(mavlink.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191)))
    assert ok.accepted
    assert codec.decode(through_wire(mavlink.MAVLink_system_time_message(1, 2))) is None
    with pytest.raises(ValueError):
        codec.cmd_offboard("other")


def test_quat_to_rotmat_matches_yaw():
    r = codec.quat_to_rotmat(_yaw_quat(math.pi / 2))
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert np.all(np.isnan(codec.quat_to_rotmat(np.zeros(4))))


def test_body_velocity_full_covariance_is_rotated_with_cross_terms():
    q = _yaw_quat(0.7)
    a = np.arange(36, dtype=float).reshape(6, 6) / 40.0
    c_body = a @ a.T + 0.1 * np.eye(6)
    msg = through_wire(_odom_msg([0, 0, 0], q, [1.0, 0.5, 0.0], child=mavlink.MAV_FRAME_BODY_FRD,
                                 vel_cov=pack_upper_triangle(c_body)))
    od = codec.decode(msg)
    t = np.eye(6)
    t[:3, :3] = codec.quat_to_rotmat(od.q_wxyz)
    np.testing.assert_allclose(od.vel_cov, t @ _f32(c_body) @ t.T, rtol=1e-6, atol=1e-7)
    assert od.vel_cov_info.usable and od.vel_cov_info.full
    np.testing.assert_allclose(od.vel_cov, od.vel_cov.T)
