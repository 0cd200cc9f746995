"""ArduPilot-flavour behaviour: GUIDED_NOGPS, climb-rate vs thrust semantics, GUID_TIMEOUT."""

import math

import pytest
from repc_sim.frames import quat_to_euler

from ._companion import mavlink

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
GUIDED_NOGPS = 20


def _guided_nogps(s):
    assert s.command(SET_MODE, 1, GUIDED_NOGPS) == 0  # no stream needed (unlike PX4 OFFBOARD)
    assert s.command(ARM, 1) == 0
    s.step(100, thrust=0.5)
    hb = s.last("HEARTBEAT")
    assert hb.custom_mode == GUIDED_NOGPS and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_thrust_is_climb_rate_by_default(session_factory):
    s = session_factory(flavour="ardupilot")
    _guided_nogps(s)
    assert s.world.body.landed  # 0.5 = hold: stays on the ground
    s.step(200, thrust=0.8)  # (0.8 - 0.5) * 2 * PILOT_SPEED_UP (2.5 m/s) = 1.5 m/s up
    assert s.world.body.vel_ned_m_s[2] == pytest.approx(-1.5, abs=0.15)
    s.step(200, thrust=0.5)
    assert abs(s.world.body.vel_ned_m_s[2]) < 0.1  # holds altitude
    z = s.world.body.pos_ned_m[2]
    s.step(100, thrust=0.5)
    assert abs(s.world.body.pos_ned_m[2] - z) < 0.1


def test_thrust_is_thrust_with_guid_options_bit3(session_factory):
    s = session_factory(flavour="ardupilot")
    s.comp.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32)
    echo = s._collect_until("PARAM_VALUE", 3.0)
    assert echo is not None and echo.param_value == 8.0
    _guided_nogps(s)
    assert s.world.body.landed  # 0.5 < hover throttle: stays down
    thrust = 0.7
    s.step(100, thrust=thrust)
    v1 = s.world.body.vel_ned_m_s[2]
    s.step(100, thrust=thrust)
    v2 = s.world.body.vel_ned_m_s[2]
    assert v2 < v1 < -0.3  # accelerating climb, not a held climb rate
    veh = s.world.vehicle
    assert s.world.body.thrust_n == pytest.approx(veh.rotor_count * veh.thrust_n(thrust), rel=0.02)


def test_guid_timeout_levels_and_holds_altitude(session_factory):
    s = session_factory(flavour="ardupilot", timeout_s=0.003)
    _guided_nogps(s)
    s.step(150, thrust=0.8)
    s.step(50, roll_rad=math.radians(10), thrust=0.6)
    assert quat_to_euler(s.world.body.q_wxyz)[0] > math.radians(8)
    s.idle(250)  # 2.5 s < GUID_TIMEOUT (3 s): still the last setpoint
    assert quat_to_euler(s.world.body.q_wxyz)[0] > math.radians(8)
    s.idle(250)
    roll, pitch, _ = quat_to_euler(s.world.body.q_wxyz)
    assert abs(roll) < math.radians(1) and abs(pitch) < math.radians(1)
    assert abs(s.world.body.vel_ned_m_s[2]) < 0.15


def test_ardupilot_streams_ekf_status_not_odometry(session_factory):
    s = session_factory(flavour="ardupilot")
    s.step(100, thrust=0.5)
    assert s.count("ODOMETRY") == 0 and s.count("LOCAL_POSITION_NED_COV") == 0
    ekf = s.seen["EKF_STATUS_REPORT"][-1]
    assert 0 < ekf.pos_horiz_variance < 1 and 0 < ekf.velocity_variance < 1
    assert ekf.flags & mavlink.EKF_POS_HORIZ_REL
    assert s.command(SET_MODE, 1, 77) == 2  # unknown mode number: DENIED
