"""Preflight parameter check end to end, and a flight that cannot end exits.

* ArduPilot plant (``repc-sim --flavour ardupilot --lockstep --param GUID_OPTIONS=0``) and the
  daemon with the demo's settings, real loopback UDP: the daemon reads GUID_OPTIONS, refuses,
  publishes the error event naming the parameter, its value and the fix, never requests
  GUIDED_NOGPS nor arms, and exits after ``supervisor.stopped_terminal_s`` (bounded time).
* FakePX4 whose heartbeat stops mid-flight: the daemon stops commanding (heartbeat_lost) and,
  with ``stopped_terminal_s``, exits with ``stopped`` and the reason in its summary.
"""

from __future__ import annotations

import json
import socket
import sys
import time
from pathlib import Path

import yaml

from repc_companion.config import build_settings
from repc_companion.demo.run import demo_config, free_port, run_pair
from repc_companion.telemetry.mcap_log import read_channels

from ._daemon import Daemon
from ._fake_px4 import OFFBOARD, FakePX4

FIX = "set GUID_OPTIONS to 8 (bit 3: thrust as thrust)"


def test_ardupilot_guid_options_0_refused_without_a_mode_change_or_arm(tmp_path):
    port, zport = free_port(), free_port(socket.SOCK_STREAM)
    cfg = demo_config("hover", "robust-epc", port, zport, tmp_path, False, "ardupilot", {})
    build_settings(cfg)
    assert cfg["supervisor"]["stopped_terminal_s"] == 3.0
    cfg_path, summary = tmp_path / "daemon.yaml", tmp_path / "daemon_summary.json"
    cfg_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    truth = tmp_path / "truth.mcap"
    sim_cmd = [sys.executable, "-m", "repc_sim", "--scenario", "hover", "--flavour", "ardupilot",
               "--mavlink", f"udpout:127.0.0.1:{port}", "--seed", "0", "--lockstep",
               "--truth-log", str(truth), "--duration", "60", "--param", "GUID_OPTIONS=0"]
    rc, wall = run_pair(cfg_path, summary, sim_cmd, tmp_path, 35.0)
    log = (tmp_path / "daemon.log").read_text(errors="replace")
    assert rc == 0, f"the daemon did not exit on its own (rc {rc}):\n{log[-2000:]}"
    s = json.loads(summary.read_text())
    print(f"\nrefused in {wall:.1f} s wall: {s['stop_reason']}")
    assert s["state"] == "stopped" and s["param_check"] == "failed"
    assert s["stop_reason"].startswith("param_check_failed: ") and FIX in s["stop_reason"]
    assert s["commands_sent"] == {}                  # no mode change, no arm, no hand-back
    events = read_channels(tmp_path / "daemon.mcap")["repc/sitl1/events"]
    failed = [e for e in events if e["kind"] == "param_check_failed"]
    assert len(failed) == 1 and failed[0]["severity"] == "error"
    assert "GUID_OPTIONS = 0" in failed[0]["message"] and FIX in failed[0]["message"]
    assert [e["kind"] for e in events].count("exit") == 1
    # The plant saw no mode change and no arming (its own event log).
    plant = [e["text"] for k, v in read_channels(truth).items() if k.endswith("/events")
             for e in v]
    assert not [t for t in plant if "mode" in t or "armed" in t], plant


def test_heartbeat_loss_stops_commanding_and_the_daemon_exits_with_the_reason(tmp_path):
    cfg = {"supervisor": {"heartbeat_timeout_s": 1.5, "stopped_terminal_s": 0.5}}
    d = Daemon(tmp_path, cfg)
    ap = FakePX4(d.port).start()
    try:
        d.start()
        assert ap.wait(lambda: ap.armed and ap.custom_mode == OFFBOARD, 15.0), d.output()[-2000:]
        time.sleep(0.3)
        ap.hb_period = 1e9                        # the autopilot's heartbeat stops
        t_stop = time.monotonic()
        rc = d.wait(15.0)
        assert rc == 0, d.output()[-2000:]
        late = ap.setpoints(since=t_stop + 1.5 + 0.3)
        assert late == [], f"{len(late)} setpoints after the heartbeat was lost"
    finally:
        d.stop()
        ap.close()
    s = d.summary()
    assert s["state"] == "stopped" and s["stop_reason"].startswith("heartbeat_lost: ")
    assert s["param_check"] == "passed"
    kinds = [e["kind"] for e in d.events()]
    assert "heartbeat_lost" in kinds and kinds.count("exit") == 1
    assert "param_check_passed" in kinds


def test_demo_config_lockstep_uses_the_autopilot_clock_real_time_the_wall():
    lock = demo_config("hover", "robust-epc", 1, 2, Path("/tmp"), False, "px4", {})
    real = demo_config("hover", "robust-epc", 1, 2, Path("/tmp"), True, "px4", {})
    assert lock["supervisor"]["heartbeat_clock"] == "autopilot"
    assert real["supervisor"]["heartbeat_clock"] == "wall"
    for cfg in (lock, real):
        s = build_settings(cfg).supervisor
        assert s.stopped_terminal_s == 3.0 and s.heartbeat_timeout_s == 3.0
