"""Lockstep as a separate program on the wire: same seed -> identical truth logs; speed-up."""

import re

import numpy as np
import pytest
from repc_sim.scenario import load_scenario
from repc_sim.truthlog import read_events, read_truth

from ._companion import Companion, fly_lockstep, free_udp_port, start_plant, stop_plant

FLIGHT_S = 60.0


def _lockstep_flight(tmp_path, tag: str, seed: int, flight_s: float = FLIGHT_S):
    port = free_udp_port()
    comp = Companion(port)
    log = tmp_path / f"truth_{tag}.mcap"
    proc = start_plant(
        "--scenario",
        "linear_noise",
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        "--lockstep",
        "--lockstep-timeout",
        "2.0",  # a loaded machine must not turn a late answer into a lost setpoint
        "--seed",
        str(seed),
        "--truth-log",
        str(log),
        "--duration",
        str(flight_s),
    )
    try:
        assert comp.wait_for("HEARTBEAT", 20.0) is not None
        hover = load_scenario("linear_noise").vehicle.hover_throttle()
        steps = fly_lockstep(comp, flight_s, hover)
        proc.wait(timeout=30)
    finally:
        out, err = stop_plant(proc)
        comp.close()
    assert proc.returncode == 0, err
    speed = float(re.search(r"speed-up ([0-9.]+)x", out).group(1))
    return log, steps, speed, out


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lockstep")
    return _lockstep_flight(tmp, "a", 7), _lockstep_flight(tmp, "b", 7)


def test_same_seed_gives_identical_truth_logs(two_runs):
    (log_a, steps_a, _, out_a), (log_b, steps_b, _, _) = two_runs
    assert steps_a == steps_b == round(FLIGHT_S / 0.01)
    assert "0 lost setpoints" in out_a
    truth_a, truth_b = read_truth(log_a), read_truth(log_b)
    assert len(truth_a) == round(FLIGHT_S / 0.01) + 1
    assert truth_a == truth_b
    assert log_a.read_bytes() == log_b.read_bytes()


def test_truth_log_shows_the_flown_motion_and_context(two_runs):
    (log, _, _, _), _ = two_runs
    truth = read_truth(log)
    for key in (
        "t_s",
        "pos_ned_m",
        "vel_ned_m_s",
        "q_wxyz",
        "wind_ned_m_s",
        "pos_noise_sigma_m",
        "mode",
        "armed",
    ):
        assert key in truth[0], key
    late = [r for r in truth if r["t_s"] > 10.0]
    z = np.array([r["pos_ned_m"][2] for r in late])
    assert np.all(np.abs(z + 2.0) < 0.5)  # the companion's altitude hold at 2 m
    assert all(r["mode"] == "OFFBOARD" and r["armed"] for r in late)
    sig = {round(r["pos_noise_sigma_m"], 4) for r in truth}
    assert sig == {0.002, round(np.hypot(0.03, 0.002), 4)}  # both noise regions were visited
    events = [e["text"] for e in read_events(log)]
    assert "armed" in events and any("OFFBOARD" in e for e in events)


def test_lockstep_speedup_is_reported(two_runs, capsys):
    (_, _, speed_a, _), (_, _, speed_b, _) = two_runs
    with capsys.disabled():  # shown in the normal test output
        print(
            f"\nrepc-sim lockstep speed-up over real time for a {FLIGHT_S:.0f} s flight: "
            f"{speed_a:.1f}x, {speed_b:.1f}x"
        )
    # The figure is printed (a benchmark's job); what is asserted is the lockstep property
    # itself: the plant is not paced by the wall clock. The margin is wide because this runs
    # beside other suites on a shared 2-core VM (3.9x was seen there under load; ~20x idle).
    assert max(speed_a, speed_b) > 1.5


def test_different_seed_differs(tmp_path, two_runs):
    (log_a, _, _, _), _ = two_runs
    log_c, _, _, _ = _lockstep_flight(tmp_path, "c", 8, flight_s=10.0)
    truth_a = read_truth(log_a)[: round(10.0 / 0.01) + 1]
    truth_c = read_truth(log_c)
    assert len(truth_c) == len(truth_a)
    assert [r["pos_noise_sigma_m"] for r in truth_c] == [r["pos_noise_sigma_m"] for r in truth_a]
    assert truth_c != truth_a  # other noise draws, same region schedule


