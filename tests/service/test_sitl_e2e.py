"""Issue 5 end-to-end acceptance: `repc-companion demo` flights (the bundled SITL plant and the
daemon as separate processes on real UDP MAVLink, lockstep, seeded), a separate Zenoh
subscriber process, and the experience database across a restart.

Metrics come from the plant's truth log (``demo.metrics``), never from the controller's own
estimate. Each lockstep flight costs ~12-20 s of wall time; the default run flies three
(robust seed 0 -> non-robust seed 0 -> robust seed 0 again on the first flight's database),
the seed sweep is ``slow``.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from repc_companion.demo.run import fly

from ._daemon import free_port

SUBSCRIBER = Path(__file__).with_name("zenoh_subscriber.py")
VEHICLE = "sitl1"          # demo.scenarios.DEFAULTS
LAPS = 5


def demo(workdir: Path, controller: str, seed: int, *, state_dir: Path | None = None,
         sets: list[str] | None = None) -> dict:
    """One lockstep linear_noise flight through ``demo.run.fly``; the summary plus the
    daemon's own statistics (``daemon``) and its startup event."""
    workdir.mkdir(parents=True, exist_ok=True)
    args = argparse.Namespace(scenario="linear_noise", controller=controller, seed=seed,
                              log=None, state_dir=str(state_dir) if state_dir else None,
                              realtime=False, flavour="px4", timeout=240.0, json=True,
                              set=list(sets or []))
    summary = fly(args, workdir)
    summary["daemon"] = json.loads((workdir / "daemon_summary.json").read_text())
    from repc_companion.telemetry.mcap_log import read_channels
    events = read_channels(workdir / "daemon.mcap").get(f"repc/{VEHICLE}/events", [])
    summary["startup"] = next(e["message"] for e in events if e["kind"] == "startup")
    summary["event_kinds"] = [e["kind"] for e in events]
    summary["noise"] = [(st["pos_ned_m"][1], st["meas_noise_source"], st["meas_noise_diag"])
                        for st in read_channels(workdir / "daemon.mcap").get(
                            f"repc/{VEHICLE}/state", [])]
    print(f"\n{controller} seed {seed}: " + json.dumps(
        {k: summary[k] for k in ("violations", "violating_steps", "max_violation",
                                 "intermediate_steps_per_lap", "db_size", "misses", "hits",
                                 "final_state", "wall_s", "cycle_us")}))
    return summary


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Robust EPC seed 0 (with a Zenoh subscriber process listening), EPC seed 0, and Robust
    EPC seed 0 again on the first flight's database. Flown once for the module."""
    root = tmp_path_factory.mktemp("sitl")
    state = root / "state"
    zport = free_port(socket.SOCK_STREAM)
    sub = subprocess.Popen(
        [sys.executable, str(SUBSCRIBER), "--connect", f"tcp/127.0.0.1:{zport}",
         "--vehicle", VEHICLE, "--timeout", "240"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = demo(root / "robust1", "robust-epc", 0, state_dir=state,
                     sets=[f"telemetry.listen_endpoints=[tcp/127.0.0.1:{zport}]"])
        time.sleep(0.5)
        sub.send_signal(signal.SIGTERM)
        out, err = sub.communicate(timeout=20)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait(10)
    assert sub.returncode == 0, err[-2000:]
    zenoh_out = json.loads(out.strip().splitlines()[-1])
    print(f"zenoh subscriber: {json.dumps(zenoh_out)[:600]}")
    epc = demo(root / "epc", "epc", 0)
    second = demo(root / "robust2", "robust-epc", 0, state_dir=state)
    return {"robust": first, "epc": epc, "second": second, "zenoh": zenoh_out}


def test_robust_epc_flies_linear_noise_within_the_velocity_limit(flights):
    s = flights["robust"]
    assert s["final_state"] == "done"                   # take-off, 5 laps, landed, disarmed
    assert len(s["intermediate_steps_per_lap"]) == LAPS
    assert s["controlled_s"] > 25.0
    # At most one true violation of <= 0.1 m/s over the 5 laps.
    assert s["violations"] <= 1
    assert s["max_violation"] <= 0.1


def test_v_comes_from_the_motion_capture_and_follows_its_injected_noise(flights):
    """The plant's mocap sends its own ODOMETRY (component 197) with the variance in force:
    sigma 0.002 m, and 0.03 m more while |y| < 0.5 m (the scenario's noise region). The
    daemon's V is that variance (floored at the SITL's 0.002 m), with the velocity
    unmeasured (sigma_worst): the paper's broadcast of the sensor's noise to Robust EPC."""
    s = flights["robust"]
    assert "noise_source" in s["event_kinds"]
    noise = s["noise"]
    assert len(noise) > 100
    assert sum(src == "vo" for _, src, _ in noise) >= 0.99 * len(noise)
    inside = [d for y, src, d in noise if src == "vo" and abs(y) < 0.4]
    outside = [d for y, src, d in noise if src == "vo" and abs(y) > 0.6]
    assert len(inside) > 50 and len(outside) > 50
    in_region = 0.002 ** 2 + 0.03 ** 2
    assert all(abs(d[0] - in_region) < 1e-9 and d[3] == 1.0 for d in inside)
    assert all(abs(d[0] - 0.002 ** 2) < 1e-12 and d[3] == 1.0 for d in outside)


def test_non_robust_epc_violates_repeatedly_on_the_same_seed(flights):
    r, e = flights["robust"], flights["epc"]
    assert e["final_state"] == "done"
    assert e["violations"] >= 2, e["violations"]          # repeatedly: separate events
    assert e["violating_steps"] > r["violating_steps"]


def test_database_grows_and_the_intermediate_controller_is_not_needed_in_the_last_laps(flights):
    s = flights["robust"]
    assert "starting empty" in s["startup"]
    assert s["db_size"] > 0 and s["daemon"]["added"] > 0
    per_lap = s["intermediate_steps_per_lap"]
    # Paper Fig. 11: the intermediate controller is no longer needed in the last laps.
    assert per_lap[-1] == 0 and per_lap[-2] == 0, per_lap


def test_zenoh_subscriber_process_receives_telemetry_and_snapshot(flights):
    z = flights["zenoh"]
    counts = z["counts"]
    assert counts.get("state", 0) > 100 and counts.get("control", 0) > 100, counts
    assert counts.get("events", 0) >= 1 and counts.get("db", 0) >= 1, counts
    assert z["bad"] == {}, z["bad"]                        # every payload repc.v1, right type
    assert z["snapshot"] is not None, z                   # the queryable answered
    assert 1 <= z["snapshot"]["size"] == z["snapshot"]["entries"] <= flights["robust"]["db_size"]
    assert z["snapshot"]["layout"]
    assert z["alive"].get("put", 0) >= 1                  # liveliness token seen
    # Every event reached Zenoh (none dropped). The subscriber may join after the first
    # ones (lockstep flies ~10x real time): what it saw live is in the flight log's order,
    # the last ``events/recent`` answer is the flight log's events up to that moment, and
    # between the two it has the end of the mission.
    logged = flights["robust"]["event_kinds"]
    assert flights["robust"]["daemon"]["telemetry"]["dropped"]["events"] == 0
    rest = iter(logged)
    assert all(k in rest for k in z["event_kinds"]), (z["event_kinds"], logged)
    recent = z["recent_kinds"]
    assert recent and recent == logged[:len(recent)], (recent, logged)
    assert "mission_finished" in {*z["event_kinds"], *recent}, (z["event_kinds"], recent)


def test_database_persists_across_a_restart_and_the_second_flight_misses_less(flights):
    first, second = flights["robust"], flights["second"]
    assert f"loaded {first['db_size']} experience entries" in second["startup"]
    assert second["final_state"] == "done"
    assert second["violations"] <= 1 and second["max_violation"] <= 0.1
    assert second["misses"] < first["misses"], (first["misses"], second["misses"])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_seed_sweep_robust_vs_non_robust(tmp_path, seed):
    """On every seed: Robust EPC within the acceptance (<= 1 violation of <= 0.1 m/s), and
    non-robust EPC violates on more steps than Robust EPC does."""
    r = demo(tmp_path / "robust", "robust-epc", seed)
    e = demo(tmp_path / "epc", "epc", seed)
    assert r["violations"] <= 1 and r["max_violation"] <= 0.1
    assert e["violations"] >= 2
    assert e["violating_steps"] > r["violating_steps"]
