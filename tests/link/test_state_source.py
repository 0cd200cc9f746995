"""LOCAL_POSITION_NED (+ COV, ATTITUDE_QUATERNION, EKF_STATUS_REPORT) -> Odometry assembly."""

import math

import numpy as np
import pytest

from repc_companion.config import ConfigError, build_settings
from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.link.connection import Slot
from repc_companion.link.covariance import pack_upper_triangle
from repc_companion.link.measurement_noise import NoiseMapping, measurement_noise_from_odometry
from repc_companion.link.state_source import (
    LocalPositionAssembler,
    LocalPositionMapping,
    StateSource,
    ekf_flags_problem,
    resolve_state_source,
)

from ._wire import through_wire

NAN = math.nan
GOOD = (codec.EKF_ATTITUDE | codec.EKF_VELOCITY_HORIZ | codec.EKF_VELOCITY_VERT
        | codec.EKF_POS_HORIZ_REL | codec.EKF_POS_VERT_ABS | codec.EKF_PRED_POS_HORIZ_REL)


def lpn(t_ms, pos=(0.0, 0.0, -1.0), vel=(0.0, 0.0, 0.0)):
    return codec.decode(through_wire(mavlink.MAVLink_local_position_ned_message(t_ms, *pos, *vel)))


def att(t_ms, q=(1.0, 0.0, 0.0, 0.0), rates=(0.1, 0.2, 0.3)):
    return codec.decode(through_wire(mavlink.MAVLink_attitude_quaternion_message(
        t_ms, *q, *rates, [0, 0, 0, 0])))


def ekf(flags=GOOD, vel=0.1, ph=0.2, pv=0.4):
    return codec.decode(through_wire(mavlink.MAVLink_ekf_status_report_message(
        flags, vel, ph, pv, 0.0, 0.0, 0.0)))


def lpn_cov(t_us, cov9):
    return codec.decode(through_wire(mavlink.MAVLink_local_position_ned_cov_message(
        t_us, mavlink.MAV_ESTIMATOR_TYPE_VIO, 0, 0, -1, 0, 0, 0, 0, 0, 0,
        pack_upper_triangle(cov9))))


def test_ekf_mapping_sigma_is_ratio_times_gate_sigma_with_floor():
    m = LocalPositionMapping(ekf_vel_gate_sigma_m_s=0.4, ekf_pos_horiz_gate_sigma_m=0.5,
                             ekf_pos_vert_gate_sigma_m=1.0, ekf_pos_sigma_floor_m=0.05,
                             ekf_vel_sigma_floor_m_s=0.02)
    a = LocalPositionAssembler(m)
    od = a.assemble(lpn(1000, vel=(0.5, -0.2, 0.1)), 10.0, attitude=att(1000),
                    ekf=ekf(vel=0.25, ph=0.04, pv=0.3), ekf_t_rx_s=9.9)
    assert isinstance(od, codec.Odometry)
    assert od.time_usec == 1_000_000 and od.reset_counter == 0 and od.quality_pct == -1
    assert od.frame_id == od.child_frame_id == mavlink.MAV_FRAME_LOCAL_NED
    np.testing.assert_allclose(od.vel_ned_m_s, [0.5, -0.2, 0.1], rtol=1e-6)
    # horizontal 0.04 * 0.5 = 0.02 < floor 0.05; down 0.3 * 1.0; velocity 0.25 * 0.4
    np.testing.assert_allclose(np.diag(od.pose_cov)[:3], [0.05**2, 0.05**2, 0.3**2], rtol=1e-6)
    np.testing.assert_allclose(np.diag(od.vel_cov)[:3], [0.1**2] * 3, rtol=1e-6)
    assert od.pose_cov[0, 1] == 0.0 and np.isnan(od.pose_cov[3, 3])
    assert od.pose_cov_info.usable and od.vel_cov_info.usable
    assert a.last_cov_source == "ekf_status_report"
    # the measurement noise takes the covariance (not the quality fallback)
    noise = measurement_noise_from_odometry(od, NoiseMapping())
    assert noise.pos_source == noise.vel_source == "covariance"


def test_default_mapping_inverts_the_bundled_plants_report():
    # repc-sim ardupilot: normalized = sqrt(var) / 0.5
    sigma_p, sigma_v = 0.03, 0.06
    od = LocalPositionAssembler().assemble(
        lpn(20), 1.0, attitude=att(20),
        ekf=ekf(vel=sigma_v / 0.5, ph=sigma_p / 0.5, pv=sigma_p / 0.5), ekf_t_rx_s=1.0)
    np.testing.assert_allclose(np.sqrt(np.diag(od.pose_cov)[:3]), sigma_p, rtol=1e-6)
    np.testing.assert_allclose(np.sqrt(np.diag(od.vel_cov)[:3]), sigma_v, rtol=1e-6)


@pytest.mark.parametrize(("flags", "word"), [
    (GOOD | codec.EKF_UNINITIALIZED, "uninitialized"),
    (GOOD | codec.EKF_CONST_POS_MODE, "constant-position"),
    (GOOD | codec.EKF_GPS_GLITCH, "GPS glitch"),
    (GOOD & ~codec.EKF_VELOCITY_VERT, "attitude/velocity"),
    (GOOD & ~codec.EKF_POS_HORIZ_REL, "horizontal position"),
    (GOOD & ~codec.EKF_POS_VERT_ABS, "vertical position"),
])
def test_invalid_ekf_flags_make_the_covariance_unusable_even_with_a_fresh_cov(flags, word):
    assert word in ekf_flags_problem(flags)
    a = LocalPositionAssembler()
    od = a.assemble(lpn(500), 2.0, attitude=att(500), ekf=ekf(flags), ekf_t_rx_s=2.0,
                    cov=lpn_cov(500_000, np.eye(9) * 0.01), cov_t_rx_s=2.0)
    assert od.pose_cov is None and od.vel_cov is None
    assert not od.pose_cov_info.usable and word in od.pose_cov_info.reason
    assert a.last_cov_source == "" and a.counters.cov_unusable == 1
    # the cycle's estimate marks it unusable -> the supervisor's conservative bound
    assert np.isfinite(od.pos_ned_m).all()


def test_horizontal_absolute_position_and_agl_height_are_valid_too():
    flags = (GOOD & ~codec.EKF_POS_HORIZ_REL & ~codec.EKF_POS_VERT_ABS) \
        | codec.EKF_POS_HORIZ_ABS | codec.EKF_POS_VERT_AGL
    assert ekf_flags_problem(flags) == ""


@pytest.mark.parametrize("bad", [NAN, -0.1, 1.5])
def test_ekf_normalized_variance_nan_negative_or_above_the_limit_is_unusable(bad):
    od = LocalPositionAssembler().assemble(lpn(0), 0.0, ekf=ekf(ph=bad), ekf_t_rx_s=0.0)
    assert od.pose_cov is None and not od.vel_cov_info.usable


def test_fresh_local_position_ned_cov_wins_over_the_ekf_mapping():
    a = np.arange(81, dtype=float).reshape(9, 9) / 200.0
    cov9 = a @ a.T + np.eye(9) * 0.01
    asm = LocalPositionAssembler()
    od = asm.assemble(lpn(1000), 5.0, attitude=att(1000), ekf=ekf(), ekf_t_rx_s=5.0,
                      cov=lpn_cov(980_000, cov9), cov_t_rx_s=4.98)
    assert asm.last_cov_source == "local_position_ned_cov"
    np.testing.assert_allclose(od.pose_cov[:3, :3], cov9[:3, :3], rtol=1e-5)
    np.testing.assert_allclose(od.vel_cov[:3, :3], cov9[3:6, 3:6], rtol=1e-5)
    assert od.pose_cov_info.usable and od.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VIO
    # stale COV (0.5 s older on the boot clock) -> the EKF mapping
    od2 = asm.assemble(lpn(1500), 5.5, ekf=ekf(), ekf_t_rx_s=5.5,
                       cov=lpn_cov(1_000_000, cov9), cov_t_rx_s=5.0)
    assert asm.last_cov_source == "ekf_status_report" and od2.pose_cov_info.usable
    # unknown COV (first element NaN) -> the EKF mapping
    nan_cov = codec.decode(through_wire(mavlink.MAVLink_local_position_ned_cov_message(
        1_500_000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, [NAN] * 45)))
    asm.assemble(lpn(1510), 5.51, ekf=ekf(), ekf_t_rx_s=5.5, cov=nan_cov, cov_t_rx_s=5.5)
    assert asm.last_cov_source == "ekf_status_report"


def test_epoch_stamped_cov_is_aged_by_receive_time():
    epoch_us = 1_700_000_000_000_000
    asm = LocalPositionAssembler()
    asm.assemble(lpn(100), 7.0, cov=lpn_cov(epoch_us, np.eye(9) * 0.01), cov_t_rx_s=6.95)
    assert asm.last_cov_source == "local_position_ned_cov"
    asm.assemble(lpn(110), 7.5, cov=lpn_cov(epoch_us, np.eye(9) * 0.01), cov_t_rx_s=6.95)
    assert asm.last_cov_source == ""


def test_missing_messages():
    asm = LocalPositionAssembler()
    od = asm.assemble(lpn(100), 1.0)                       # no attitude, no EKF, no COV
    assert np.isnan(od.q_wxyz).all() and np.isnan(od.rates_frd_rad_s).all()
    assert od.pose_cov is None and "no fresh covariance" in od.pose_cov_info.reason
    # an EKF report received more than ekf_max_age_s before the sample is not used
    asm.assemble(lpn(110), 10.0, ekf=ekf(), ekf_t_rx_s=8.5)
    assert asm.last_cov_source == "" and "no fresh" in asm.last_cov_problem


def test_stale_attitude_gives_nan_quaternion():
    m = LocalPositionMapping(attitude_max_age_s=0.1)
    asm = LocalPositionAssembler(m)
    q = np.array([math.cos(0.2), 0.0, 0.0, math.sin(0.2)])
    fresh = asm.assemble(lpn(1000), 1.0, attitude=att(920, q=2 * q))
    np.testing.assert_allclose(fresh.q_wxyz, q, atol=1e-7)     # normalized
    np.testing.assert_allclose(fresh.rates_frd_rad_s, [0.1, 0.2, 0.3], rtol=1e-6)
    stale = asm.assemble(lpn(1200), 1.2, attitude=att(920, q=q))
    assert np.isnan(stale.q_wxyz).all() and np.isnan(stale.rates_frd_rad_s).all()
    assert asm.counters.stale_attitude == 1
    zero = asm.assemble(lpn(1210), 1.21, attitude=att(1210, q=(0, 0, 0, 0)))
    assert np.isnan(zero.q_wxyz).all()


def test_position_jump_beyond_the_prediction_is_a_synthetic_reset():
    asm = LocalPositionAssembler(LocalPositionMapping(reset_jump_m=0.5))
    # moving at 2 m/s north, 10 Hz: 0.2 m per sample is motion, not a reset
    t, p = 0, 0.0
    for _ in range(5):
        od = asm.assemble(lpn(t, pos=(p, 0, -1), vel=(2, 0, 0)), t / 1e3)
        t, p = t + 100, p + 0.2
    assert od.reset_counter == 0
    od = asm.assemble(lpn(t, pos=(p + 0.8, 0, -1), vel=(2, 0, 0)), t / 1e3)   # +0.8 m jump
    assert od.reset_counter == 1 and asm.counters.resets == 1
    od = asm.assemble(lpn(t + 100, pos=(p + 1.0, 0, -1), vel=(2, 0, 0)), t / 1e3 + 0.1)
    assert od.reset_counter == 1                            # continuing from the new origin
    od = asm.assemble(lpn(50, pos=(p + 1.0, 0, -1)), t / 1e3 + 0.2)   # time went backwards
    assert od.reset_counter == 2
    # NaN samples do not disturb the detector
    od = asm.assemble(lpn(60, pos=(NAN, 0, -1)), t / 1e3 + 0.3)
    assert od.reset_counter == 2 and np.isnan(od.pos_ned_m[0])
    od = asm.assemble(lpn(70, pos=(p + 1.0, 0, -1)), t / 1e3 + 0.4)
    assert od.reset_counter == 2


def test_resolve_state_source_per_flavour():
    assert resolve_state_source("auto", "px4") == "odometry"
    assert resolve_state_source("auto", "ardupilot") == "local_position"
    assert resolve_state_source("odometry", "ardupilot") == "odometry"
    assert resolve_state_source("local_position", "px4") == "local_position"
    with pytest.raises(ValueError, match="state_source"):
        resolve_state_source("gps", "px4")


class _Conn:
    def __init__(self):
        self.slots = {}

    def put(self, value, t_rx):
        prev = self.slots.get(type(value))
        self.slots[type(value)] = Slot(value, t_rx, 1 if prev is None else prev.count + 1)

    def latest(self, cls):
        return self.slots.get(cls)


def test_state_source_latest_assembles_each_sample_once_and_lists_its_intervals():
    s = build_settings({"supervisor": {"autopilot": "ardupilot"},
                        "link": {"odometry_rate_hz": 50,
                                 "local_position": {"cov_rate_hz": 10}}})
    src = StateSource.from_settings(s)
    assert src.kind == "local_position" and src.marker is codec.LocalPositionNed
    assert src.message_intervals() == [(32, 50.0), (31, 50.0), (193, 5.0), (64, 10.0)]
    conn = _Conn()
    assert src.latest(conn) is None
    conn.put(att(100), 1.0)
    conn.put(ekf(), 1.0)
    conn.put(lpn(100), 1.0)
    a = src.latest(conn)
    assert a.t_rx_s == 1.0 and a.count == 1 and isinstance(a.value, codec.Odometry)
    assert src.latest(conn) is a and src.assembler.counters.samples == 1
    assert src.cov_source == "ekf_status_report"
    conn.put(lpn(110, pos=(0, 0, -1.01)), 1.01)
    b = src.latest(conn)
    assert b is not a and b.count == 2 and src.assembler.counters.samples == 2
    px4 = StateSource.from_settings(build_settings({"supervisor": {"autopilot": "px4"}}))
    assert px4.marker is codec.Odometry and px4.message_intervals() == [(331, 100.0)]
    assert px4.latest(conn) is None and px4.cov_source == "odometry"


@pytest.mark.parametrize(("key", "value"), [
    ("ekf_pos_horiz_gate_sigma_m", 0), ("attitude_max_age_s", -1.0), ("reset_jump_m", NAN),
    ("cov_rate_hz", -1), ("ekf_max_age_s", True), ("ekf_status_rate_hz", 5000),
])
def test_local_position_settings_errors_name_the_field_and_value(key, value):
    with pytest.raises(ConfigError) as exc:
        build_settings({"link": {"local_position": {key: value}}})
    msg = str(exc.value)
    assert msg.startswith(f"link.local_position.{key}:") and repr(value) in msg, msg
