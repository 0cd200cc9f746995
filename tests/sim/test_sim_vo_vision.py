"""The position source's reports the ArduPilot VIO way (``telemetry.vo_message: vision``):
VISION_POSITION_ESTIMATE (102) and, when the source measures velocity, VISION_SPEED_ESTIMATE
(103) from component 197 instead of its ODOMETRY. Decoded from the raw UDP datagrams on loopback
against the truth log of the same steps, and against the ODOMETRY of a run with the same seed
(the same measurements: the truth log has the noise sigma in force, not the noisy sample)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from repc_sim.cli import main
from repc_sim.endpoint import resolve_vo_message
from repc_sim.errors import SimUserError
from repc_sim.frames import quat_to_euler
from repc_sim.scenario import load_scenario, parse_scenario
from repc_sim.world import World

from ._companion import DT_US, VO_COMPONENT, scenario_with, truth_by_us

VPE, VSE = "VISION_POSITION_ESTIMATE", "VISION_SPEED_ESTIMATE"
ATT_VAR = math.radians(0.5) ** 2
DIAG21 = [0, 6, 11, 15, 18, 20]  # the diagonal of a row-major 6x6 upper triangle
DIAG9 = [0, 4, 8]  # the diagonal of a row-major 3x3


def _flight(raw_plant, tmp_path, scn, duration_s, tag):
    """Arm + AUTO.TAKEOFF at t = 0, lockstep to duration_s (seed 3); (plant, truth by us)."""
    log = tmp_path / f"truth_{tag}.mcap"
    p = raw_plant(scn, duration_s=duration_s, truth_log=str(log))
    p.takeoff()
    return p, truth_by_us(log)


def _by_usec(msgs) -> dict:
    return {m.usec: m for m in msgs}


def _check_placement(p, types):
    """Each datagram with a report: exactly ``types`` from the source, adjacent, the last of
    them right before the step marker (the datagram's last frame), stamped with the marker's
    step (the source's HEARTBEAT ahead of them: test_sim_vo_odometry.py)."""
    n = 0
    for msgs in p.datagrams:
        src = [(i, m) for i, m in enumerate(msgs) if m.get_srcComponent() == VO_COMPONENT]
        report = [(i, m) for i, m in src if m.get_type() != "HEARTBEAT"]
        if not report:
            continue
        marker = p._marker(msgs)
        assert marker is not None, "a source report outside a step datagram"
        assert [m.get_type() for _, m in report] == types
        idx = [i for i, _ in report]
        assert idx == list(range(idx[0], idx[0] + len(types)))  # adjacent, position first
        assert idx[-1] + 1 == msgs.index(marker) and msgs[-1] is marker
        assert {m.usec for _, m in report} == {p._t_us(marker)}
        assert all(m.get_srcSystem() == 1 and m.reset_counter == 0 for _, m in report)
        n += 1
    return n


@pytest.mark.parametrize(
    ("y0_m", "var_m2", "seconds"),
    [
        (0.0, 0.002**2 + 0.03**2, 3.0),  # inside linear_noise's |y| < 0.5 m region: 9.04e-4
        (-1.8, 0.002**2, 1.5),  # the bundled start, outside it (the climb drifts toward y = 0)
    ],
)
def test_mocap_sends_vision_position_estimate_only(raw_plant, tmp_path, y0_m, var_m2, seconds):
    initial = {"pos_ned_m": [0.0, y0_m, 0.0], "yaw_rad": 0.6}
    scn = scenario_with("linear_noise", initial=initial, vo_message="vision")
    p, truth = _flight(raw_plant, tmp_path, scn, seconds, "vision")
    # position only: no VISION_SPEED_ESTIMATE, no ODOMETRY from the source
    assert {m.get_type() for m in p.source()} == {"HEARTBEAT", VPE}
    end_us = round(seconds * 1e6)
    assert _check_placement(p, [VPE]) >= end_us // DT_US + 1
    vpe = _by_usec(p.source(VPE))
    assert sorted(vpe) == list(range(0, end_us + 1, DT_US))  # 100 Hz: every measurement once
    resid = []
    for t_us, m in vpe.items():
        r = truth[t_us]
        assert (abs(r["pos_ned_m"][1]) < 0.5) == (y0_m == 0.0), t_us  # in the region or not
        cov = np.array(m.covariance)
        assert cov[DIAG21[:3]] == pytest.approx([var_m2] * 3, rel=1e-6), t_us
        assert cov[DIAG21[0]] == pytest.approx(r["pos_noise_sigma_m"] ** 2, rel=1e-6)
        assert cov[DIAG21[3:]] == pytest.approx([ATT_VAR] * 3, rel=1e-6)
        assert np.all(np.delete(cov, DIAG21) == 0.0)
        # the true attitude as ZYX Euler angles
        assert [m.roll, m.pitch, m.yaw] == pytest.approx(quat_to_euler(r["q_wxyz"]), abs=1e-6)
        resid += list((np.array([m.x, m.y, m.z]) - r["pos_ned_m"]) / math.sqrt(var_m2))
    assert vpe[0].yaw == pytest.approx(0.6, abs=1e-6) and -truth[end_us]["pos_ned_m"][2] > 1.0
    assert 0.85 < np.std(resid) < 1.15 and abs(np.mean(resid)) < 0.15  # measured, not filtered
    # the same measurements as the source's ODOMETRY of a run with the same seed
    odo_scn = scenario_with("linear_noise", initial=initial)
    q, _ = _flight(raw_plant, tmp_path, odo_scn, seconds, "odometry")
    odo = q.vo_by_time()
    assert sorted(odo) == sorted(vpe) and not q.source(VPE)
    for t_us, m in vpe.items():
        o = odo[t_us]
        assert (m.x, m.y, m.z) == (o.x, o.y, o.z)
        assert m.covariance == o.pose_covariance


def test_vo_sends_position_then_speed_with_the_measured_velocity(raw_plant, tmp_path):
    scn = scenario_with("hexarotor_vo", vo_message="vision")
    p, truth = _flight(raw_plant, tmp_path, scn, 4.0, "vision")
    assert {m.get_type() for m in p.source()} == {"HEARTBEAT", VPE, VSE}
    assert _check_placement(p, [VPE, VSE]) >= 201
    vpe, vse = _by_usec(p.source(VPE)), _by_usec(p.source(VSE))
    assert sorted(vpe) == sorted(vse) == list(range(0, 4_000_001, 2 * DT_US))  # 50 Hz source
    # one sender for the source: consecutive sequence numbers over HEARTBEAT, VPE and VSE
    seqs = [m.get_seq() for m in p.source()]
    assert seqs == [i % 256 for i in range(len(seqs))]
    source = World(scn, "px4", 0).source  # VisualOdometry of the scenario
    resid = []
    for t_us, m in vse.items():
        r = truth[t_us]
        sp, sv = source.sigmas(np.array(r["pos_ned_m"]), np.array(r["vel_ned_m_s"]))
        pos_cov, vel_cov = np.array(vpe[t_us].covariance), np.array(m.covariance)
        assert pos_cov[DIAG21[:3]] == pytest.approx(sp**2, rel=1e-6), t_us
        assert vel_cov[DIAG9] == pytest.approx(sv**2, rel=1e-6), t_us
        assert vel_cov[DIAG9] == pytest.approx(np.square(r["vel_noise_sigma_m_s"]), rel=1e-6)
        assert np.all(np.delete(vel_cov, DIAG9) == 0.0)
        p_ = vpe[t_us]
        z = np.array([p_.x, p_.y, p_.z, m.x, m.y, m.z])
        true = np.concatenate([r["pos_ned_m"], r["vel_ned_m_s"]])
        resid += list((z - true) / np.concatenate([sp, sv]))
    # at rest on the ground at t = 0: exactly the base sigmas
    v = scn.sensors.vo
    assert vse[0].covariance == pytest.approx(
        [v.vel_sigma_m_s**2, 0, 0, 0] * 2 + [v.vel_sigma_m_s**2], rel=1e-6
    )
    # the climb to 2.5 m degrades VO: the variances carried change
    assert max(vse[t].covariance[0] for t in vse) > 4 * vse[0].covariance[0]
    assert 0.85 < np.std(resid) < 1.15 and abs(np.mean(resid)) < 0.15
    # the same measurements as the source's ODOMETRY of a run with the same seed
    q, _ = _flight(raw_plant, tmp_path, scenario_with("hexarotor_vo"), 4.0, "odometry")
    odo = q.vo_by_time()
    assert sorted(odo) == sorted(vse)
    for t_us, m in vse.items():
        o = odo[t_us]
        assert (m.x, m.y, m.z) == (o.vx, o.vy, o.vz)
        assert (vpe[t_us].x, vpe[t_us].y, vpe[t_us].z) == (o.x, o.y, o.z)
        assert m.covariance == [o.velocity_covariance[i] for i in (0, 1, 2, 1, 6, 7, 2, 7, 11)]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize(
    ("scenario", "types", "every_us"),
    [("linear_noise", [VPE], 40_000), ("hexarotor_vo", [VPE, VSE], 40_000)],
)
def test_vision_is_throttled_like_the_odometry(raw_plant, flavour, scenario, types, every_us):
    """telemetry.vo_odometry_rate_hz is the rate of the source's reports, whatever the message:
    25 Hz sends every 4th measurement of the 100 Hz mocap and every 2nd of the 50 Hz VO; before
    either flavour's marker (PX4 ODOMETRY, ArduPilot LOCAL_POSITION_NED)."""
    scn = scenario_with(scenario, vo_message="vision", vo_odometry_rate_hz=25.0)
    p = raw_plant(scn, flavour=flavour)
    p.steps()
    assert _check_placement(p, types) >= 26
    for mtype in types:
        times = sorted({m.usec for m in p.source(mtype)})
        assert times == list(range(0, 1_000_001, every_us)), mtype


def test_frozen_lockstep_repeats_the_t0_vision_reports(raw_plant):
    """Before the first setpoint a lockstep plant re-sends its t = 0 state once per wall second;
    the source's t = 0 HEARTBEAT and reports go with it (same content, next sequence numbers)."""
    p = raw_plant(scenario_with("hexarotor_vo", vo_message="vision"), duration_s=0.04)
    p.next_marker()
    p.recv(2.5)  # the re-send ~1 s later
    frozen = [d for d in p.datagrams if p._marker(d) is not None]
    assert len(frozen) == 2
    src = [m for d in frozen for m in d if m.get_srcComponent() == VO_COMPONENT]
    assert [m.get_type() for m in src] == ["HEARTBEAT", VPE, VSE] * 2
    assert [m.get_seq() for m in src] == list(range(6))
    for a, b in ((src[1], src[4]), (src[2], src[5])):
        assert a.usec == b.usec == 0 and a.get_payload() == b.get_payload()
    p.steps()
    assert sorted(m.usec for m in p.source(VSE)[2:]) == [20_000, 40_000]


def test_vo_message_default_and_choice():
    assert load_scenario("hexarotor_vo").telemetry.vo_message == "auto"
    assert resolve_vo_message("auto", "px4") == "odometry"
    assert resolve_vo_message("auto", "ardupilot") == "vision"
    assert resolve_vo_message("odometry", "ardupilot") == "odometry"
    raw = {"name": "x", "vehicle": "quadrotor_0p79kg", "telemetry": {"vo_message": "vision"}}
    assert parse_scenario(raw).telemetry.vo_message == "vision"


@pytest.mark.parametrize(("value", "shown"), [("vpe", "'vpe'"), (102, "102"), (None, "None")])
def test_bad_vo_message_names_field_and_value(value, shown):
    raw = {"name": "x", "vehicle": "quadrotor_0p79kg", "telemetry": {"vo_message": value}}
    with pytest.raises(SimUserError) as err:
        parse_scenario(raw)
    msg = str(err.value)
    assert f"telemetry.vo_message = {shown}" in msg and "'auto', 'odometry' or 'vision'" in msg
    assert "\n" not in msg


def test_bad_vo_message_in_a_scenario_file_is_one_cli_line(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("name: x\nvehicle: quadrotor_0p79kg\ntelemetry: {vo_message: VISION}\n")
    assert main(["--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("repc-sim: error: telemetry.vo_message = 'VISION': ")
    assert err.count("\n") == 1 and "Traceback" not in err
