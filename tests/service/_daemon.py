"""Start the real daemon (`python -m repc_companion run`) as a process on free loopback ports."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml

from repc_companion.config import build_settings, merge
from repc_companion.demo.run import stop_process
from repc_companion.telemetry.mcap_log import read_channels

REPO = Path(__file__).resolve().parents[2]


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: A short hover mission against the fake autopilot (it never moves: the flight logic runs,
#: the vehicle does not follow). Fast failsafe timings so each test takes a few seconds.
BASE: dict = {
    "vehicle": {"id": "svc1", "params": "quadrotor_0_79kg"},
    "controller": {"mode": "robust-epc", "horizon": 25, "capacity": 300},
    "adaptation": {"kind": "none"},
    "mission": {"type": "hover", "pos_ned_m": [0.0, 0.0, -1.0], "duration_s": 60.0},
    "takeoff": {"climb_speed_m_s": 0.8, "accel_m_s2": 0.5, "hover_s": 0.5},
    "supervisor": {"autopilot": "px4", "handback_mode": "land", "state_timeout_s": 0.2,
                   "stale_hold_s": 0.5, "resume_after_stale": False,
                   "warning_interval_s": 0.1},
    "telemetry": {"mode": "peer"},
    "loop": {"rate_hz": 100, "trigger": "deadline", "exit_when_done": True},
}


class Daemon:
    """One daemon process. ``cfg`` overrides ``BASE``; ports, state dir and log are set here."""

    def __init__(self, tmp: Path, cfg: dict | None = None, env: dict | None = None,
                 name: str = "daemon"):
        self.tmp = Path(tmp)
        self.port = free_port()
        self.zenoh_port = free_port(socket.SOCK_STREAM)
        self.log_path = self.tmp / f"{name}.mcap"
        self.summary_path = self.tmp / f"{name}_summary.json"
        self.out_path = self.tmp / f"{name}.log"
        self.cfg = merge(merge(BASE, {
            "link": {"url": f"udpin:127.0.0.1:{self.port}"},
            "telemetry": {"listen_endpoints": [f"tcp/127.0.0.1:{self.zenoh_port}"]},
            "persistence": {"state_dir": str(self.tmp / "state")},
            "log": {"path": str(self.log_path)},
        }), cfg or {})
        build_settings(self.cfg)   # a bad test config fails here, not in the child
        self.cfg_path = self.tmp / f"{name}.yaml"
        self.cfg_path.write_text(yaml.safe_dump(self.cfg, sort_keys=False))
        self.env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        for var in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
            self.env.pop(var, None)
        self.env.update(env or {})
        self.proc: subprocess.Popen | None = None
        self._out = None

    def start(self) -> Daemon:
        self._out = open(self.out_path, "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "repc_companion", "run", "--config", str(self.cfg_path),
             "--summary", str(self.summary_path), "--log-level", "info"],
            stdout=self._out, stderr=subprocess.STDOUT, env=self.env, cwd=self.tmp)
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM, wait; SIGKILL if it does not exit. Returns the exit code."""
        p = self.proc
        if p is None:
            return None
        stop_process(p, timeout_s)
        if self._out is not None:
            self._out.close()
            self._out = None
        return p.returncode

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def __enter__(self) -> Daemon:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------ results
    def output(self) -> str:
        with contextlib.suppress(OSError):
            return self.out_path.read_text(errors="replace")
        return ""

    def summary(self) -> dict:
        return json.loads(self.summary_path.read_text())

    def channel(self, name: str) -> list[dict]:
        ch = read_channels(self.log_path)
        return ch.get(f"repc/{self.cfg['vehicle']['id']}/{name}", [])

    def events(self) -> list[dict]:
        return self.channel("events")


def wait_until(predicate, timeout_s: float, poll_s: float = 0.01):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        time.sleep(poll_s)
    return None
