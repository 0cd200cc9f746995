"""ArduPilot (GUIDED_NOGPS) end to end: the bundled plant with ``--flavour ardupilot`` and the
daemon as separate processes on real loopback UDP MAVLink, lockstep, seeded.

The plant then streams LOCAL_POSITION_NED (the step marker), ATTITUDE_QUATERNION and
EKF_STATUS_REPORT and no ODOMETRY: the daemon's state comes from
``link.state_source: auto`` -> ``local_position`` (``link/state_source.py``). The demo starts
the plant with ``--param GUID_OPTIONS=8`` (bit 3: ``thrust`` is thrust, as the README requires
on a real ArduCopter). Outcomes come from the plant's truth log.

Default: ``linear_noise`` with Robust EPC (take-off, 5 laps, land, disarm; <= 1 violation of
<= 0.1 m/s; ~30 s wall on 2 cores). ``slow``: ``hover``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from repc_companion.demo.run import fly
from repc_companion.telemetry.mcap_log import read_channels

REPO = Path(__file__).resolve().parents[2]
VEHICLE = "sitl1"


def fly_ardupilot(workdir: Path, scenario: str, seed: int = 0) -> dict:
    """One lockstep ``demo.run.fly`` flight against the ArduPilot-flavoured plant (the demo
    sets its GUID_OPTIONS to 8); the demo summary plus the daemon's events, its state
    messages' cov_source values, the plant's events and the daemon's statistics."""
    workdir.mkdir(parents=True, exist_ok=True)
    args = argparse.Namespace(scenario=scenario, controller="robust-epc", seed=seed,
                              log=None, state_dir=None, realtime=False, flavour="ardupilot",
                              timeout=240.0, json=True, set=[])
    out = fly(args, workdir)
    truth = workdir / "truth.mcap"
    dch = read_channels(workdir / "daemon.mcap")
    events = dch.get(f"repc/{VEHICLE}/events", [])
    out["event_kinds"] = [e["kind"] for e in events]
    out["noise_events"] = [e for e in events if e["kind"] == "noise_source"]
    states = dch.get(f"repc/{VEHICLE}/state", [])
    out["cov_sources"] = sorted({m.get("cov_source") for m in states})
    out["noise"] = [(m["meas_noise_source"], m["meas_noise_diag"]) for m in states
                    if m.get("meas_noise_diag") is not None]
    tch = read_channels(truth)
    out["plant_events"] = [e["text"] for k, v in tch.items() if k.endswith("/events")
                           for e in v]
    out["daemon"] = json.loads((workdir / "daemon_summary.json").read_text())
    print(f"\nardupilot {scenario} seed {seed}: " + json.dumps(
        {k: out[k] for k in ("violations", "violating_steps", "max_violation",
                             "tracking_rms_m", "controlled_s", "intermediate_steps_per_lap",
                             "db_size", "hits", "misses", "final_state", "sim_s", "wall_s",
                             "cycle_us", "cov_sources")}))
    return out


def _assert_flew_guided_nogps(s: dict) -> None:
    assert s["final_state"] == "done", s["final_state"]       # took off, flew, landed, disarmed
    assert any("GUIDED_NOGPS" in t for t in s["plant_events"]), s["plant_events"]
    assert any("LAND" in t for t in s["plant_events"]), s["plant_events"]
    assert s["cov_sources"] == ["ekf_status_report"], s["cov_sources"]
    link = s["daemon"]["link"]
    assert link["decode_errors"] == 0 and link["send_errors"] == 0, link


def test_ardupilot_linear_noise_robust_epc_within_the_velocity_limit(tmp_path):
    s = fly_ardupilot(tmp_path / "linear", "linear_noise")
    _assert_flew_guided_nogps(s)
    assert len(s["intermediate_steps_per_lap"]) == 5
    assert s["controlled_s"] > 25.0
    assert s["violations"] <= 1 and s["max_violation"] <= 0.1
    # The plant's mocap reports the ArduPilot way (VISION_POSITION_ESTIMATE, no speed: it
    # measures position only) and V is its variance: 2 mm, and 3 cm more in the noise region
    # (the SITL floor is 2 mm), the velocity unmeasured (sigma_worst 1 m/s).
    noise = s["noise"]
    assert len(noise) > 100
    assert sum(src == "vo" for src, _ in noise) >= 0.99 * len(noise)
    pos_var = {round(d[0], 10) for src, d in noise if src == "vo"}
    assert pos_var <= {round(0.002 ** 2, 10), round(0.002 ** 2 + 0.03 ** 2, 10)}, pos_var
    assert len(pos_var) == 2 and all(d[3] == 1.0 for src, d in noise if src == "vo")
    first = s["noise_events"][0]
    assert first["data"]["message"] == "VISION_POSITION_ESTIMATE", first


@pytest.mark.slow
def test_ardupilot_hover_takes_off_hovers_and_lands(tmp_path):
    s = fly_ardupilot(tmp_path / "hover", "hover")
    _assert_flew_guided_nogps(s)
    assert s["controlled_s"] > 10.0
    assert s["violations"] == 0
    assert s["tracking_rms_m"] < 0.1
