"""PX4-flavour MAVLink behaviour over the real wire (pymavlink companion, lockstep plant)."""

import math

import numpy as np
import pytest
from repc_sim.frames import quat_to_euler
from repc_sim.scenario import load_scenario

from ._companion import mavlink

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3
OFFBOARD = 6 << 16
LOITER = (4 << 16) | (3 << 24)
LAND = (4 << 16) | (6 << 24)


def _offboard_airborne(s, climb_steps=150, thrust=0.75):
    """Stream > 1 s, arm, enter OFFBOARD and climb."""
    s.step(110, thrust=0.0)
    assert s.command(ARM, 1) == ACCEPTED
    assert s.command(SET_MODE, 1, 6) == ACCEPTED
    s.step(climb_steps, thrust=thrust)
    assert not s.world.body.landed


def test_offboard_refused_without_prior_stream(session_factory):
    s = session_factory()
    assert s.command(SET_MODE, 1, 6) == DENIED  # nothing streamed yet (time frozen)
    s.step(50, thrust=0.0)
    assert s.command(SET_MODE, 1, 6) == DENIED  # 0.5 s of stream is not enough
    s.step(60, thrust=0.0)
    assert s.command(SET_MODE, 1, 6) == ACCEPTED  # > 1 s
    s.step(100, thrust=0.0)
    assert s.last("HEARTBEAT").custom_mode == OFFBOARD
    assert s.command(SET_MODE, 0, 6) == DENIED  # custom-mode flag missing


def test_arming_rules(session_factory):
    s = session_factory()
    assert s.command(ARM, 2) == DENIED  # param1 must be 0 or 1
    assert s.command(ARM, 0) == ACCEPTED  # disarming a disarmed vehicle is a no-op
    _offboard_airborne(s)
    assert s.command(ARM, 1) == ACCEPTED  # already armed
    assert s.command(ARM, 0) == DENIED  # in air
    assert s.world.autopilot.armed
    assert s.command(ARM, 0, 21196) == ACCEPTED  # forced
    s.step(20, thrust=0.75)
    assert not s.world.autopilot.armed and s.world.body.rotor_throttle.max() < 0.05
    assert s.last("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arm_refused_in_land_mode_and_auto_disarm_preflight(session_factory):
    s = session_factory()
    assert s.command(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    assert s.command(ARM, 1) == DENIED
    assert s.command(SET_MODE, 1, 4, 3) == ACCEPTED  # AUTO.LOITER
    assert s.command(ARM, 1) == ACCEPTED
    s.step(1010, thrust=0.0)  # COM_DISARM_PRFLT = 10 s without takeoff
    assert not s.world.autopilot.armed
    assert any("no takeoff" in text for _, text in s.world.autopilot.events)


def _lose_setpoints(s, seconds):
    s.idle(round(seconds / 0.01))


def test_setpoint_loss_falls_back_to_hold(session_factory):
    s = session_factory(timeout_s=0.003)
    _offboard_airborne(s)
    s.step(30, thrust=s.world.vehicle.hover_throttle())
    _lose_setpoints(s, 0.9)
    assert s.world.autopilot.mode.name == "OFFBOARD"  # COM_OF_LOSS_T = 1 s not reached
    _lose_setpoints(s, 2.1)
    assert s.world.autopilot.mode.name == "AUTO.LOITER"
    assert s.plant.lost_setpoints >= 300
    assert abs(s.world.body.vel_ned_m_s[2]) < 0.3 and not s.world.body.landed
    assert any("failsafe" in text for _, text in s.world.autopilot.events)
    assert s.last("HEARTBEAT").custom_mode == LOITER


def test_setpoint_loss_lands_when_configured_by_param(session_factory):
    s = session_factory(timeout_s=0.003)
    # COM_OBL_RC_ACT = 4 (land), INT32 sent bytewise as PX4 does.
    import struct

    wire = struct.unpack("<f", struct.pack("<i", 4))[0]
    s.comp.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", wire, mavlink.MAV_PARAM_TYPE_INT32)
    echo = s._collect_until("PARAM_VALUE", 3.0)
    assert echo is not None and struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
    _offboard_airborne(s, climb_steps=60)
    s.step(40, thrust=0.55)  # slow the climb: the last setpoint persists during the loss
    _lose_setpoints(s, 1.2)
    assert s.world.autopilot.mode.name == "AUTO.LAND"
    _lose_setpoints(s, 5.0)
    assert s.world.body.landed and not s.world.autopilot.armed  # landed and auto-disarmed


def test_takeoff_and_land_commands(session_factory):
    s = session_factory()
    assert s.command(mavlink.MAV_CMD_NAV_TAKEOFF) == DENIED  # disarmed
    assert s.command(ARM, 1) == ACCEPTED
    assert s.command(mavlink.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
    s.step(500, thrust=0.0)
    assert abs(s.world.body.pos_ned_m[2] + 2.5) < 0.3  # MIS_TAKEOFF_ALT
    assert s.world.autopilot.mode.name == "AUTO.LOITER"
    ext = s.seen["EXTENDED_SYS_STATE"][-1]
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert s.command(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED
    s.step(600, thrust=0.0)
    assert s.world.body.landed and not s.world.autopilot.armed


@pytest.mark.parametrize("scenario", ["linear_noise", "hexarotor_vo"])
def test_takeoff_at_t0_climbs_where_the_vehicle_stands(session_factory, scenario):
    """A takeoff commanded while the lockstep plant is still frozen at t = 0 holds the start
    point horizontally (it used to aim at the origin: the autopilot had seen no estimate)."""
    s = session_factory(scenario)
    start = s.world.body.pos_ned_m.copy()
    assert np.hypot(*start[:2]) > 1.0                     # these scenarios start off-origin
    assert s.command(ARM, 1) == ACCEPTED
    assert s.command(mavlink.MAV_CMD_NAV_TAKEOFF) == ACCEPTED
    s.step(500, thrust=0.0)
    assert s.world.autopilot.mode.name == "AUTO.LOITER"
    drift = np.hypot(*(s.world.body.pos_ned_m[:2] - start[:2]))
    assert drift < 0.15, (start, s.world.body.pos_ned_m)


def test_message_interval_and_request_message(session_factory):
    s = session_factory()
    s.step(10, thrust=0.0)
    lpn = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    attq = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    assert s.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 100_000) == ACCEPTED  # 10 Hz
    assert s.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attq, -1) == ACCEPTED
    s.seen.clear()
    s.step(100, thrust=0.0)
    assert s.count("LOCAL_POSITION_NED") == 10
    assert s.count("ATTITUDE_QUATERNION") == 0
    assert s.count("ODOMETRY") == 100
    assert s.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attq, 0) == ACCEPTED  # default
    s.seen.clear()
    s.step(100, thrust=0.0)
    assert s.count("ATTITUDE_QUATERNION") == 50
    assert s.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148) == ACCEPTED
    ver = (s.seen.get("AUTOPILOT_VERSION") or [None])[-1] or s._collect_until(
        "AUTOPILOT_VERSION", 3
    )
    assert ver is not None and ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert s.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999) == UNSUPPORTED
    s.comp.mav.timesync_send(0, 123456789)
    ts = s._collect_until("TIMESYNC", 3.0)
    assert ts is not None and ts.ts1 == 123456789 and ts.tc1 == round(s.t_s * 1e9)
    assert s.command(31000) == UNSUPPORTED


def test_type_mask_throttle_ignore_and_body_rates(session_factory):
    s = session_factory()
    _offboard_airborne(s, climb_steps=100, thrust=0.72)
    s.step(50, thrust=0.0, type_mask=7 | 64)  # THROTTLE_IGNORE: keep 0.72
    assert s.world.autopilot.setpoint.thrust == pytest.approx(0.72, abs=1e-6)
    assert s.world.body.vel_ned_m_s[2] < -1.0  # still climbing
    hover = s.world.vehicle.hover_throttle()
    # ATTITUDE_IGNORE: track body rates (roll and pitch given, 0; yaw rate 0.5 rad/s)
    for _ in range(100):
        s.comp.mav.set_attitude_target_send(
            0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.5, hover
        )
        s._next_marker()
    att = s.seen["ATTITUDE_QUATERNION"][-1]
    assert abs(att.yawspeed - 0.5) < 0.05 and abs(att.rollspeed) < 0.05
    # everything ignored (7 | 64 | 128): dropped, as PX4 drops it (the lockstep still steps);
    # the previous setpoint stays, and it is no keep-alive: COM_OF_LOSS_T (1 s) later the
    # offboard-loss failsafe
    s.step(50, roll_rad=0.2, thrust=hover)
    s.step(30, thrust=0.0, type_mask=7 | 64 | 128)
    sp = s.world.autopilot.setpoint
    assert sp.q_wxyz is not None and sp.thrust == pytest.approx(hover, abs=1e-6)
    assert abs(quat_to_euler(s.world.body.q_wxyz)[0] - 0.2) < 0.02
    assert s.world.autopilot.mode.name == "OFFBOARD"
    s.step(80, thrust=0.0, type_mask=7 | 64 | 128)
    assert s.world.autopilot.mode.name == "AUTO.LOITER"      # 1.1 s of ticks only
    # the ticks never refreshed the setpoint
    assert s.world.autopilot.setpoint.t_s < s.world.t_s - 1.0


def test_odometry_frames_covariance_and_status(session_factory):
    s = session_factory()
    odo = s.step(5, thrust=0.0)
    assert odo.frame_id == mavlink.MAV_FRAME_LOCAL_NED
    assert odo.child_frame_id == mavlink.MAV_FRAME_LOCAL_NED
    assert odo.quality == 100 and odo.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT
    cov = s.world.estimator.cov_pv
    iu = np.triu_indices(3)
    pose = np.array(odo.pose_covariance)
    assert np.allclose(pose[[0, 1, 2, 6, 7, 11]], cov[:3, :3][iu], rtol=1e-5)
    vel = np.array(odo.velocity_covariance)
    assert np.allclose(vel[[0, 6, 11]], np.diag(cov[3:, 3:]), rtol=1e-5)
    assert np.isfinite(pose).all()
    for name in ("SYS_STATUS", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED_COV"):
        assert s.count(name) >= 1, name
    assert s.seen["EXTENDED_SYS_STATE"][-1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    hb = s.last("HEARTBEAT")
    assert (hb.autopilot, hb.type) == (mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_QUADROTOR)
    assert hb.custom_mode == LOITER


def test_odometry_diagonal_only_option(session_factory):
    base = load_scenario("hover")
    scn = base.model_copy(
        update={"telemetry": base.telemetry.model_copy(update={"odometry_cov_diagonal_only": True})}
    )
    s = session_factory(scn)
    odo = s.step(5, thrust=0.0)
    pose = odo.pose_covariance
    diag = {0, 6, 11, 15, 18, 20}
    assert all(math.isnan(v) for i, v in enumerate(pose) if i not in diag)
    assert all(math.isfinite(pose[i]) and pose[i] > 0 for i in diag)


def test_set_mode_message_command_int_and_capabilities(session_factory):
    s = session_factory()
    s.comp.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)  # legacy SET_MODE
    s.step(5, thrust=0.0)
    assert s.world.autopilot.mode.name == "AUTO.LAND"
    # COMMAND_INT carries the same commands (x/y are int32 there)
    s.comp.mav.command_int_send(1, 1, 0, SET_MODE, 0, 0, 1, 4, 3, 0, 0, 0, 0)
    ack = s._collect_until("COMMAND_ACK", 3.0, lambda m: m.command == SET_MODE)
    assert ack is not None and ack.result == ACCEPTED
    assert ack.target_system == 42 and ack.target_component == 191
    assert s.world.autopilot.mode.name == "AUTO.LOITER"
    assert s.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ACCEPTED
    assert "AUTOPILOT_VERSION" in s.seen
    # a command for another system is not ours: no ACK, no effect
    s.comp.mav.command_long_send(7, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert s._collect_until("COMMAND_ACK", 0.3) is None
    assert not s.world.autopilot.armed


def test_lockstep_runs_at_real_time_pace_while_setpoints_stay_away(session_factory):
    import time

    s = session_factory(timeout_s=0.05)
    _offboard_airborne(s, climb_steps=30, thrust=0.6)
    assert s.command(mavlink.MAV_CMD_NAV_LAND) == ACCEPTED  # the companion stops streaming
    t0 = time.monotonic()
    s.idle(150)  # 1.5 s of simulated time
    wall = time.monotonic() - t0
    assert 1.4 < wall < 4.0  # ~real time, not 150 x the 50 ms timeout (7.5 s)
    assert s.plant.lost_setpoints >= 150
    assert s.step(1, thrust=0.0) is not None  # a setpoint resumes lockstep


def test_commands_to_another_component_are_not_the_autopilots(session_factory):
    """PX4 takes a command for its own component (1) or all (0): one for the position
    source's component (197) is not acknowledged by the autopilot nor applied."""
    s = session_factory()
    s.comp.mav.command_long_send(1, 197, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert s._collect_until("COMMAND_ACK", 0.5, lambda m: m.command == ARM) is None
    assert not s.world.autopilot.armed
    s.comp.mav.command_long_send(1, 0, ARM, 0, 0, 0, 0, 0, 0, 0, 0)      # to all: taken
    ack = s._collect_until("COMMAND_ACK", 3.0, lambda m: m.command == ARM)
    assert ack is not None and ack.result == ACCEPTED


def test_landed_in_offboard_auto_disarms_after_com_disarm_land(session_factory):
    """A vehicle put on the ground in OFFBOARD after a takeoff is disarmed by PX4 after
    COM_DISARM_LAND (2 s), not only in AUTO.LAND."""
    s = session_factory()
    _offboard_airborne(s, climb_steps=100, thrust=0.72)
    s.step(400, thrust=0.2)                       # down, and on the ground in OFFBOARD
    assert s.world.body.landed and s.world.autopilot.mode.name == "OFFBOARD"
    s.step(250, thrust=0.2)
    assert not s.world.autopilot.armed
    assert any("COM_DISARM_LAND" in text for _t, text in s.world.autopilot.events)
