"""The position source's own ODOMETRY (component 197, what a VIO / motion-capture bridge sends)
and its HEARTBEAT: decoded from the raw UDP datagrams on loopback (frame order within a datagram
is checked), against the ground truth of the same steps (truth log)."""

from __future__ import annotations

import itertools
import math
import socket
import time

import numpy as np
import pytest
from repc_sim.errors import SimUserError
from repc_sim.scenario import load_scenario, parse_scenario
from repc_sim.world import World

from ._companion import DT_US, mavlink, scenario_with, truth_by_us
from ._companion import VO_COMPONENT as VO_COMP


def _scenario(name, initial=None, **telemetry):
    """The bundled scenario reporting by ODOMETRY (the ArduPilot flavour's default is the
    VISION_* pair) unless ``vo_message`` says otherwise."""
    return scenario_with(name, initial, **{"vo_message": "odometry", **telemetry})


def _is_vo(m) -> bool:
    return m.get_type() == "ODOMETRY" and m.get_srcComponent() == VO_COMP


def _is_source_heartbeat(m) -> bool:
    return m.get_type() == "HEARTBEAT" and m.get_srcComponent() == VO_COMP


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize(
    ("scenario", "every"), [("vertical_circle_noise_low", 1), ("hexarotor_vo", 2)]
)
def test_one_per_measurement_in_the_step_datagram_before_the_marker(
    raw_plant, flavour, scenario, every
):
    p = raw_plant(_scenario(scenario), flavour=flavour, duration_s=0.6)
    p.steps()
    steps_seen = set()
    for msgs in p.datagrams:
        vo = [i for i, m in enumerate(msgs) if _is_vo(m)]
        if not vo:
            continue
        marker = p._marker(msgs)
        assert marker is not None, "a VO ODOMETRY outside a step datagram"
        assert len(vo) == 1
        (i,) = vo
        assert i < msgs.index(marker)  # the daemon wakes on the marker: VO already parsed
        m = msgs[i]
        assert m.time_usec == p._t_us(marker)  # the autopilot's boot clock, same step
        assert m.get_srcSystem() == 1
        assert m.frame_id == m.child_frame_id == mavlink.MAV_FRAME_LOCAL_NED
        steps_seen.add(m.time_usec // DT_US)
    # every measurement (100 Hz mocap, 50 Hz VO) exactly once, none in between
    assert steps_seen == set(range(0, p.n_steps + 1, every))
    # its own sender: consecutive sequence numbers of its own (its HEARTBEAT included),
    # unrelated to component 1's
    seqs = [m.get_seq() for m in p.source()]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    ap_seqs = [m.get_seq() for msgs in p.datagrams for m in msgs if m.get_srcComponent() == 1]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(ap_seqs))
    assert seqs[0] == 0 and ap_seqs[0] == 0 and len(ap_seqs) > len(seqs)
    est = {"vertical_circle_noise_low": 6, "hexarotor_vo": 3}[scenario]
    assert {m.estimator_type for m in p.vo()} == {est}
    assert {m.estimator_type for m in p.vo()} != {mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT}


def _takeoff_flight(raw_plant, tmp_path, scenario, duration_s):
    """Arm + AUTO.TAKEOFF at t = 0, then lockstep to duration_s; returns (the VO ODOMETRY by
    time_usec, the truth by time_usec)."""
    log = tmp_path / "truth.mcap"
    p = raw_plant(_scenario(scenario), duration_s=duration_s, truth_log=str(log))
    p.takeoff()
    return p.vo_by_time(), truth_by_us(log)


def test_mocap_stream_carries_the_noise_region_variance(raw_plant, tmp_path):
    """vertical_circle_noise_low: sigma 0.002 m, plus 0.03 m below 1 m altitude."""
    vo, truth = _takeoff_flight(raw_plant, tmp_path, "vertical_circle_noise_low", 4.0)
    inside = outside = 0
    resid = []
    for t_us, m in vo.items():
        r = truth[t_us]
        alt = -r["pos_ned_m"][2]
        assert m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_MOCAP and m.quality == 100
        if alt < 1.0 - 1e-6:
            var = 0.002**2 + 0.03**2
            inside += 1
        elif alt > 1.0 + 1e-6:
            var = 0.002**2
            outside += 1
        else:
            continue
        pose = np.array(m.pose_covariance)
        assert pose[[0, 6, 11]] == pytest.approx([var] * 3, rel=1e-6), (t_us, alt)
        assert pose[[15, 18, 20]] == pytest.approx([math.radians(0.5) ** 2] * 3, rel=1e-6)
        assert np.all(pose[[1, 2, 3, 4, 5, 7, 8, 9, 10, 12, 13, 14, 16, 17, 19]] == 0.0)
        assert math.isnan(m.vx) and math.isnan(m.vy) and math.isnan(m.vz)
        assert all(math.isnan(v) for v in m.velocity_covariance)
        assert all(math.isnan(v) for v in (m.rollspeed, m.pitchspeed, m.yawspeed))
        assert m.q == pytest.approx(r["q_wxyz"], abs=1e-6)  # the true attitude
        resid += list((np.array([m.x, m.y, m.z]) - r["pos_ned_m"]) / math.sqrt(var))
    # on the ground at t = 0 (altitude 0: inside), then the climb through 1 m to 2.5 m
    assert -truth[0]["pos_ned_m"][2] == 0.0 and 0 in vo
    assert inside > 20 and outside > 100
    assert len(vo) == 401
    # the measurement itself (unit normalized noise), not a filtered estimate
    assert 0.85 < np.std(resid) < 1.15 and abs(np.mean(resid)) < 0.15


def test_vo_stream_carries_the_vo_variances_velocity_and_quality(raw_plant, tmp_path):
    scn = load_scenario("hexarotor_vo")
    vo, truth = _takeoff_flight(raw_plant, tmp_path, "hexarotor_vo", 4.0)
    assert len(vo) == 201  # 50 Hz source, every measurement once
    # at rest on the ground at t = 0: sigma_pos = pos_sigma, sigma_vel = vel_sigma exactly
    v = scn.sensors.vo
    first = vo[0]
    assert np.array(first.pose_covariance)[[0, 6, 11]] == pytest.approx(
        [v.pos_sigma_m**2] * 3, rel=1e-6
    )
    assert np.array(first.velocity_covariance)[[0, 6, 11]] == pytest.approx(
        [v.vel_sigma_m_s**2] * 3, rel=1e-6
    )
    q0 = round(100 * (1 - v.vel_sigma_m_s / v.sigma_vel_at_zero_quality_m_s))
    assert first.quality == q0 == 95
    source = World(scn, "px4", 0).source  # VisualOdometry of the scenario
    resid, qualities = [], set()
    for t_us, m in vo.items():
        r = truth[t_us]
        assert m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VIO
        sp, sv = source.sigmas(np.array(r["pos_ned_m"]), np.array(r["vel_ned_m_s"]))
        pose, vel = np.array(m.pose_covariance), np.array(m.velocity_covariance)
        assert pose[[0, 6, 11]] == pytest.approx(sp**2, rel=1e-6), t_us
        assert vel[[0, 6, 11]] == pytest.approx(sv**2, rel=1e-6), t_us
        assert vel[[15, 18, 20]] == pytest.approx([math.radians(0.5) ** 2] * 3, rel=1e-6)
        assert np.all(np.delete(vel, [0, 6, 11, 15, 18, 20]) == 0.0)
        assert np.isfinite([m.vx, m.vy, m.vz]).all()
        assert m.quality == r["source_quality"]  # the measurement's quality
        qualities.add(m.quality)
        z = np.array([m.x, m.y, m.z, m.vx, m.vy, m.vz])
        true = np.concatenate([r["pos_ned_m"], r["vel_ned_m_s"]])
        resid += list((z - true) / np.concatenate([sp, sv]))
    # the climb to 2.5 m degrades VO: the stream carries the changing noise
    assert max(-r["pos_ned_m"][2] for r in truth.values()) > 2.0
    assert len(qualities) > 10 and min(qualities) < 85
    assert 0.85 < np.std(resid) < 1.15 and abs(np.mean(resid)) < 0.15


def _lockstep_vo_times(raw_plant, rate_hz, scenario="vertical_circle_noise_low", seconds=1.0):
    p = raw_plant(_scenario(scenario, vo_odometry_rate_hz=rate_hz), duration_s=seconds)
    p.steps()
    return p, sorted(p.vo_by_time())


def test_rate_zero_sends_none(raw_plant):
    p, times = _lockstep_vo_times(raw_plant, 0.0)
    assert times == [] and p.source() == []  # no HEARTBEAT from the source either
    assert sum(1 for msgs in p.datagrams if p._marker(msgs) is not None) >= 100  # it did run


@pytest.mark.parametrize(
    ("scenario", "rate", "every_us"),
    [
        ("vertical_circle_noise_low", 25.0, 40_000),  # 100 Hz mocap: every 4th measurement
        ("hexarotor_vo", 25.0, 40_000),  # 50 Hz VO: every 2nd
        ("hexarotor_vo", 100.0, 20_000),  # above the source rate: every measurement once
    ],
)
def test_rate_throttles_the_measurements(raw_plant, scenario, rate, every_us):
    _, times = _lockstep_vo_times(raw_plant, rate, scenario)
    assert np.all(np.diff(times) == every_us)
    assert times[0] == 0 and len(times) == 1_000_000 // every_us + 1  # 0 .. 1 s


def test_realtime_mode_sends_it_too(raw_plant):
    p = raw_plant(_scenario("hexarotor_vo"), lockstep=False, duration_s=1.0)
    end = time.monotonic() + 15.0
    while p.thread.is_alive() and time.monotonic() < end:
        p.recv(0.2)
    assert not p.thread.is_alive()
    while p.recv(0.2) is not None:  # what is left in the socket
        pass
    vo = p.vo()
    times = [m.time_usec for m in vo]
    assert len(vo) > 25 and times == sorted(set(times))  # ~50 Hz, each measurement once
    assert all(t % 20_000 == 0 for t in times)
    for msgs in p.datagrams:
        for i, m in enumerate(msgs):
            if _is_vo(m):
                odo = p._marker(msgs)  # px4: the autopilot's ODOMETRY streams at 100 Hz
                assert odo is not None and msgs.index(odo) > i and odo.time_usec == m.time_usec
                assert m.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VIO
    # its HEARTBEAT on the simulated clock: t = 0 and t = 1 s (the last step) of the run
    beats = [(msgs, m) for msgs in p.datagrams for m in msgs if _is_source_heartbeat(m)]
    assert [p._t_us(p._marker(msgs)) for msgs, _ in beats] == [0, 1_000_000]


@pytest.mark.parametrize(
    ("vo_message", "source_types"),
    [
        ("odometry", ["HEARTBEAT", "ODOMETRY", "ODOMETRY"]),
        ("vision", ["HEARTBEAT", *["VISION_POSITION_ESTIMATE", "VISION_SPEED_ESTIMATE"] * 2]),
    ],
)
def test_signed_like_the_autopilot_when_the_plant_signs(vo_message, source_types):
    """With signing set up on the plant's connection both components' frames are signed with
    its key and one monotonic timestamp, and verify on a receiver holding the key (the
    source's HEARTBEAT and either report kind: it shares the signing state)."""
    from repc_sim.endpoint import MavlinkEndpoint

    key = bytes(range(32))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(2.0)
        w = World(_scenario("hexarotor_vo", vo_message=vo_message), "px4", 0)
        ep = MavlinkEndpoint(f"udpout:127.0.0.1:{sock.getsockname()[1]}", w, lockstep=True)
        try:
            ep.conn.setup_signing(key, link_id=5, initial_timestamp=10**9)
            blobs = []
            for k in range(4):
                if k:
                    w.step()
                ep.send_streams()
                blobs.append(sock.recvfrom(65535)[0])
        finally:
            ep.close()

    def parse(with_key):
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        rx.signing.secret_key = with_key
        out = []
        for b in blobs:
            out += rx.parse_buffer(b) or []
        return out

    good = parse(key)
    vo = [m for m in good if m.get_srcComponent() == VO_COMP]
    assert [m.get_type() for m in vo] == source_types  # 50 Hz VO: steps 0 and 2
    assert all(m._signed and m._link_id == 5 for m in vo)
    assert all(m.get_type() != "BAD_DATA" and m._signed for m in good)
    stamps = [m._msgbuf[-12:-6] for m in good]
    ts = [int.from_bytes(s, "little") for s in stamps]
    assert ts == sorted(set(ts))  # one timestamp sequence across components 1 and 197
    bad = parse(bytes(32))  # another key: nothing verifies
    assert bad and all(m.get_type() == "BAD_DATA" for m in bad)


@pytest.mark.parametrize(("value", "shown"), [(-1, "-1"), (100.5, "100.5"), ("fast", "'fast'")])
def test_bad_rate_names_field_and_value(value, shown):
    raw = {"name": "x", "vehicle": "quadrotor_0p79kg", "telemetry": {"vo_odometry_rate_hz": value}}
    with pytest.raises(SimUserError) as err:
        parse_scenario(raw)
    msg = str(err.value)
    assert f"telemetry.vo_odometry_rate_hz = {shown}" in msg and "\n" not in msg


def test_rate_default_and_off():
    assert load_scenario("hover").telemetry.vo_odometry_rate_hz == 100.0
    raw = {"name": "x", "vehicle": "quadrotor_0p79kg", "telemetry": {"vo_odometry_rate_hz": 0}}
    assert parse_scenario(raw).telemetry.vo_odometry_rate_hz == 0.0


def test_frozen_lockstep_repeats_the_t0_measurement_with_the_state(raw_plant):
    """Before the first setpoint a lockstep plant re-sends its t = 0 state once per wall second;
    the t = 0 source ODOMETRY goes with it (same content, next sequence number)."""
    p = raw_plant(_scenario("vertical_circle_noise_low"), duration_s=0.05)
    end = time.monotonic() + 4.0
    while time.monotonic() < end and sum(1 for d in p.datagrams if p._marker(d)) < 2:
        p.recv(0.5)
    frozen = [d for d in p.datagrams if p._marker(d) is not None]
    assert len(frozen) == 2  # the first send and one re-send ~1 s later
    vo = [m for d in frozen for m in d if _is_vo(m)]
    assert [m.time_usec for m in vo] == [0, 0]
    src = [m for d in frozen for m in d if m.get_srcComponent() == VO_COMP]
    assert [m.get_type() for m in src] == ["HEARTBEAT", "ODOMETRY"] * 2  # both re-sent
    assert [m.get_seq() for m in src] == [0, 1, 2, 3]
    assert vo[0].pose_covariance == vo[1].pose_covariance and (vo[0].x, vo[0].y) == (
        vo[1].x,
        vo[1].y,
    )
    p.steps()
    assert sorted(p.vo_by_time()) == list(range(0, 50_001, 10_000))


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize("vo_message", ["odometry", "vision"])
def test_source_heartbeat_1hz_of_simulated_time_before_the_marker(raw_plant, flavour, vo_message):
    """The position source is a MAVLink component with a HEARTBEAT of its own (an onboard
    controller, not an autopilot), once per simulated second, in the step datagram with the
    autopilot's own, ahead of the source's report and of the marker (still the last frame)."""
    scn = _scenario("hexarotor_vo", vo_message=vo_message)
    p = raw_plant(scn, flavour=flavour, duration_s=3.5)
    p.steps()
    beats = []
    for msgs in p.datagrams:
        marker = p._marker(msgs)
        if marker is not None:
            assert msgs[-1] is marker
        for i, m in enumerate(msgs):
            if not _is_source_heartbeat(m):
                continue
            assert marker is not None and i < msgs.index(marker)
            ours = [j for j, x in enumerate(msgs) if x.get_type() == "HEARTBEAT" and j != i]
            assert len(ours) == 1 and msgs[ours[0]].get_srcComponent() == 1 and ours[0] < i
            # ahead of the report of the same step's measurement (steps 0, 100, ... are even)
            report = [x for x in msgs[i + 1 :] if x.get_srcComponent() == VO_COMP]
            assert report and all(x.get_type() != "HEARTBEAT" for x in report)
            beats.append((p._t_us(marker), m))
    times = [t for t, _ in beats]
    # simulated seconds (lockstep runs faster than the wall clock); the t = 0 one is repeated
    # only if the plant re-sent its frozen state before the first setpoint
    assert sorted(set(times)) == [0, 1_000_000, 2_000_000, 3_000_000]
    assert all(times.count(t) == 1 for t in times if t > 0)
    for _, m in beats:
        assert m.get_srcSystem() == 1 and m.mavlink_version == 3
        assert (m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status) == (
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
        )
    assert p.plant.lost_setpoints == 0  # lockstep undisturbed: every marker answered in time
