"""`repc-companion preflight` against the bundled plant on loopback UDP (real processes).

* PX4 plant in real time: every check passes (exit 0), the stream is measured at its 100 Hz,
  V comes from the plant's position source, and the plant saw no mode change and no arming.
* ArduPilot plant in lockstep with GUID_OPTIONS = 0: the parameter check fails naming the fix
  (exit 1); the lockstep tick kept the plant's time running, so the stream is measured.
* No autopilot, the MAVLink port taken, a database of another layout, a bad argument: one clear
  verdict each, and nothing on disk is changed.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import yaml

from repc_companion.cli import main as cli_main
from repc_companion.demo.run import demo_config, free_port, stop_process
from repc_companion.telemetry.mcap_log import read_channels

FIX = "set GUID_OPTIONS to 8 (bit 3: thrust as thrust)"


def _config(tmp_path: Path, flavour: str, realtime: bool) -> tuple[Path, int]:
    port, zport = free_port(), free_port(socket.SOCK_STREAM)
    cfg = demo_config("hover", "robust-epc", port, zport, tmp_path, realtime, flavour, {})
    path = tmp_path / "daemon.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path, port


def _preflight(cfg: Path, *args: str, timeout_s: float = 30.0):
    r = subprocess.run([sys.executable, "-m", "repc_companion", "preflight", "--config",
                        str(cfg), "--json", *args], capture_output=True, text=True,
                       timeout=timeout_s)
    report = json.loads(r.stdout) if r.stdout.strip() else None
    return r.returncode, report, r.stderr


def _by_name(report: dict) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for c in report["checks"]:
        out.setdefault(c["name"], c)
    return out


def _with_plant(tmp_path: Path, port: int, *sim_args: str):
    truth = tmp_path / "truth.mcap"
    cmd = [sys.executable, "-m", "repc_sim", "--scenario", "hover", "--mavlink",
           f"udpout:127.0.0.1:{port}", "--seed", "0", "--truth-log", str(truth),
           "--duration", "600", *sim_args]
    log = open(tmp_path / "sim.log", "wb")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), truth, log


def _plant_events(truth: Path) -> list[str]:
    return [e["text"] for k, v in read_channels(truth).items() if k.endswith("/events")
            for e in v]


def test_px4_plant_in_real_time_is_ready_and_is_not_commanded(tmp_path):
    cfg, port = _config(tmp_path, "px4", realtime=True)
    plant, truth, log = _with_plant(tmp_path, port)
    try:
        rc, report, err = _preflight(cfg, "--window", "1.5")
    finally:
        stop_process(plant)
        log.close()
    print("\n" + json.dumps(report, indent=1))
    assert rc == 0, (err, report)
    assert report["ready"] and report["verdict"] == "warn"
    checks = _by_name(report)
    # every check passes but the start (the demo's settings: loop.start auto) and perhaps the
    # round trip, a timing (a loaded machine may warn): its form only
    assert [c["name"] for c in report["checks"] if c["verdict"] != "pass"] in (
        ["start"], ["start", "round trip"])
    assert checks["start"]["message"].startswith("loop.start auto: the daemon arms")
    assert checks["round trip"]["message"].startswith("command -> COMMAND_ACK ")
    assert set(checks) == {"kernels", "database", "flight log", "telemetry", "link",
                           "autopilot", "start", "round trip", "parameters", "state stream",
                           "estimate", "takeoff", "noise source"}
    assert checks["takeoff"]["message"].endswith("to the mission's start at z = -1.00 m")
    assert checks["autopilot"]["message"].startswith("px4 (system 1, disarmed")
    assert "COM_OF_LOSS_T = 1 s" in checks["parameters"]["message"]
    stream = checks["state stream"]["message"]
    rate = float(stream.split(" Hz")[0].split()[-1])
    assert 90.0 <= rate <= 110.0, stream
    assert "(wall clock; SET_MESSAGE_INTERVAL 100 Hz accepted)" in stream
    assert "component 197 of system 1, ODOMETRY" in checks["noise source"]["message"]
    assert _plant_events(truth) == []                 # no mode change, no arming
    assert not (tmp_path / "state").exists()          # preflight writes nothing
    assert not (tmp_path / "daemon.mcap").exists()


def test_ardupilot_guid_options_0_fails_with_the_fix_in_lockstep(tmp_path):
    cfg, port = _config(tmp_path, "ardupilot", realtime=False)
    plant, truth, log = _with_plant(tmp_path, port, "--flavour", "ardupilot", "--lockstep",
                                    "--param", "GUID_OPTIONS=0")
    try:
        rc, report, err = _preflight(cfg, "--window", "1")
    finally:
        stop_process(plant)
        log.close()
    assert rc == 1, (err, report)
    assert not report["ready"] and report["verdict"] == "fail"
    checks = _by_name(report)
    failed = [c["name"] for c in report["checks"] if c["verdict"] == "fail"]
    assert failed == ["parameters"], report
    assert "GUID_OPTIONS = 0" in checks["parameters"]["message"]
    assert FIX in checks["parameters"]["message"]
    stream = checks["state stream"]["message"]
    assert stream.startswith("LOCAL_POSITION_NED 100.0 Hz") and "(autopilot clock;" in stream
    assert "VISION_POSITION_ESTIMATE" in checks["noise source"]["message"]
    assert _plant_events(truth) == []


def test_no_autopilot_and_a_database_of_another_layout(tmp_path):
    cfg, _port = _config(tmp_path, "px4", realtime=True)
    db = tmp_path / "state" / "experience_db.json"
    db.parent.mkdir()
    text = json.dumps({"format": "repc-experience-db", "version": 1,
                       "signature": {"n": 6, "horizon": 3}, "database": {"entries": []}})
    db.write_text(text)
    rc, report, _err = _preflight(cfg, "--timeout", "0.5")
    assert rc == 1
    checks = _by_name(report)
    assert checks["link"]["verdict"] == "pass"
    assert checks["autopilot"]["verdict"] == "fail"
    assert checks["autopilot"]["message"].startswith("no autopilot heartbeat in 0.5 s; "
                                                     "nothing received")
    assert "state stream" not in checks
    assert checks["database"]["verdict"] == "warn"
    assert "written for another problem layout" in checks["database"]["message"]
    assert "move it aside" in checks["database"]["message"]
    assert db.read_text() == text and sorted(p.name for p in db.parent.iterdir()) == [db.name]


def test_the_mavlink_port_taken_is_a_link_failure_with_the_hint(tmp_path):
    cfg, port = _config(tmp_path, "px4", realtime=True)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", port))
        rc, report, _err = _preflight(cfg, "--timeout", "0.5")
    assert rc == 1
    link = _by_name(report)["link"]
    assert link["verdict"] == "fail" and "is the daemon running?" in link["message"]
    assert str(port) in link["message"]


def test_bad_arguments_and_settings_are_one_line(tmp_path, capsys):
    cfg, _port = _config(tmp_path, "px4", realtime=True)
    assert cli_main(["preflight", "--config", str(cfg), "--window", "-1"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err.strip() == ("repc-companion preflight: --window must be in (0, 3600) s, "
                               "got -1")
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  alpha: 2.0\n")
    assert cli_main(["preflight", "--config", str(bad)]) == 2
    out = capsys.readouterr()
    assert len(out.err.strip().splitlines()) == 1 and "controller.alpha" in out.err
