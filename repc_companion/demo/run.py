"""`repc-companion demo`: fly a bundled scenario with the plant and the daemon as separate
processes on loopback, then summarize the flight from the plant's truth log.

Lockstep by default (the plant advances one period per setpoint, so the flight is fast and
reproducible for a seed); ``--realtime`` runs both on the wall clock.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from repc_companion.config import ConfigError, build_settings, merge
from repc_companion.control.settings import MODES
from repc_companion.demo.metrics import flight_metrics
from repc_companion.demo.scenarios import DEFAULTS, SCENARIOS


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="linear_noise", choices=sorted(SCENARIOS))
    p.add_argument("--controller", default="robust-epc", choices=MODES)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log", default=None, help="merged MCAP flight log to write")
    p.add_argument("--state-dir", default=None,
                   help="keep the experience database here (a second flight reuses it)")
    p.add_argument("--realtime", action="store_true", help="wall-clock time instead of lockstep")
    p.add_argument("--flavour", default="px4", choices=("px4", "ardupilot"))
    p.add_argument("--timeout", type=float, default=600.0, help="wall seconds before giving up")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=YAML",
                   help="override a daemon setting, e.g. --set controller.alpha=0.01")


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _overrides(items: list[str]) -> dict:
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        node = out
        *parents, leaf = key.split(".")
        for k in parents:
            node = node.setdefault(k, {})
        try:
            node[leaf] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: the value is not valid YAML "
                              f"({getattr(exc, 'problem', None) or exc})") from None
    return out


def demo_config(scenario: str, controller: str, port: int, zenoh_port: int, workdir: Path,
                realtime: bool, flavour: str, extra: dict) -> dict:
    cfg = merge(DEFAULTS, SCENARIOS[scenario])
    cfg = merge(cfg, {
        "link": {"url": f"udpin:127.0.0.1:{port}"},
        "controller": {"mode": controller},
        "telemetry": {"listen_endpoints": [f"tcp/127.0.0.1:{zenoh_port}"]},
        "persistence": {"state_dir": str(workdir / "state")},
        "log": {"path": str(workdir / "daemon.mcap")},
        # One cycle per state sample. Real time: a fallback cycle 1.5 periods after the last
        # when samples stop; lockstep: every setpoint advances the plant, so only after 0.25 s.
        "loop": {"trigger": "state", "state_timeout_s": 0.015 if realtime else 0.25,
                 # real time: the loop's thread at SCHED_FIFO when allowed (an event says
                 # when not); lockstep has no deadline to keep
                 "realtime_priority": 20 if realtime else 0},
        # A flight that cannot end (heartbeat lost, hand-back done, flight refused) exits a few
        # seconds after the supervisor stopped, with the reason in its summary, instead of
        # waiting for --timeout. Lockstep: the plant's 1 Hz heartbeat follows simulated time,
        # so its age is measured on the state samples' clock (a starved plant's time stands
        # still); real time keeps the wall clock.
        "supervisor": {"autopilot": flavour, "stopped_terminal_s": 3.0,
                       "heartbeat_clock": "wall" if realtime else "autopilot"},
    })
    if controller == "fixed-bound":
        cfg = merge({"controller": {"fixed_delta_x": [0.1, 0.1, 0.1, 0.25, 0.25, 0.25]}}, cfg)
    return merge(cfg, extra)


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGTERM, wait; SIGKILL if it does not exit in ``timeout_s``."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)


def run_pair(cfg_path: Path, summary_path: Path, sim_cmd: list[str], workdir: Path,
             timeout_s: float) -> tuple[int | None, float]:
    """Start the daemon (``cfg_path``) and the plant (``sim_cmd``), wait up to ``timeout_s``
    for the daemon to exit, stop both (by PID). (daemon exit code or None, wall s); the
    outputs go to ``workdir``/daemon.log and sim.log."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    daemon_cmd = [sys.executable, "-m", "repc_companion", "run", "--config", str(cfg_path),
                  "--summary", str(summary_path)]
    t0 = time.monotonic()
    with open(workdir / "daemon.log", "wb") as dlog, open(workdir / "sim.log", "wb") as slog:
        daemon = subprocess.Popen(daemon_cmd, stdout=dlog, stderr=subprocess.STDOUT, env=env)
        sim = subprocess.Popen(sim_cmd, stdout=slog, stderr=subprocess.STDOUT, env=env)
        try:
            try:
                rc = daemon.wait(timeout_s)
            except subprocess.TimeoutExpired:
                rc = None
        finally:
            stop_process(daemon)
            stop_process(sim)
    return rc, time.monotonic() - t0


def fly(args, workdir: Path) -> dict:
    port, zport = free_port(), free_port(socket.SOCK_STREAM)
    extra = _overrides(args.set)
    cfg = demo_config(args.scenario, args.controller, port, zport, workdir, args.realtime,
                      args.flavour, extra)
    if args.state_dir:
        cfg["persistence"]["state_dir"] = args.state_dir
    build_settings(cfg)                      # fail here, in the parent, on a bad setting
    cfg_path = workdir / "daemon.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    truth_path = workdir / "truth.mcap"
    summary_path = workdir / "daemon_summary.json"
    sim_cmd = [sys.executable, "-m", "repc_sim", "--scenario", args.scenario,
               "--flavour", args.flavour, "--mavlink", f"udpout:127.0.0.1:{port}",
               "--seed", str(args.seed), "--truth-log", str(truth_path), "--duration", "600"]
    if not args.realtime:
        sim_cmd.append("--lockstep")
    if args.flavour == "ardupilot":
        # Set up like the README's ArduCopter: SET_ATTITUDE_TARGET.thrust is thrust, not a
        # climb rate (GUID_OPTIONS bit 3).
        sim_cmd += ["--param", "GUID_OPTIONS=8"]
    rc, wall_s = run_pair(cfg_path, summary_path, sim_cmd, workdir, args.timeout)
    if rc != 0 or not summary_path.exists():
        tail = (workdir / "daemon.log").read_text(errors="replace").splitlines()[-15:]
        raise RuntimeError(f"the daemon did not finish cleanly (exit {rc}); its log:\n"
                           + "\n".join(tail))
    return summarize(cfg, truth_path, workdir / "daemon.mcap", summary_path, wall_s,
                     Path(args.log) if args.log else None)


def summarize(cfg, truth_path, daemon_log, summary_path, wall_s, merged_path=None) -> dict:
    from repc_companion.telemetry.mcap_log import merge_logs, read_channels

    truth_ch = read_channels(truth_path)
    truth = next((v for k, v in truth_ch.items() if k.endswith("/truth")), [])
    dch = read_channels(daemon_log)
    control = next((v for k, v in dch.items() if k.endswith("/control")), [])
    daemon = json.loads(Path(summary_path).read_text())
    m = flight_metrics(truth, control, cfg["constraints"]["vel_max_m_s"])
    if merged_path is not None:
        plant_events = {k: k.rsplit("/", 1)[0] + "/plant_events" for k in truth_ch
                        if k.endswith("/events")}
        merge_logs(merged_path, [daemon_log, truth_path], renames=[None, plant_events],
                   metadata={"repc.flight": {"config": json.dumps(cfg)}})
    sim_s = (truth[-1]["t_s"] - truth[0]["t_s"]) if truth else 0.0
    return {**m, "db_size": daemon["db_size"], "hits": daemon["hits"],
            "misses": daemon["misses"], "query_us": _pp(daemon["query_us"]),
            "cycle_us": _pp(daemon["cycle_us"]), "deadline_misses": daemon["deadline_misses"],
            "final_state": daemon["state"], "stop_reason": daemon.get("stop_reason", ""),
            "model_error_ratio_max": daemon.get("model_error_ratio_max"),
            "sim_s": round(sim_s, 2), "wall_s": round(wall_s, 2),
            "cpu_s": round(daemon.get("cpu_s", 0.0), 2)}


def _pp(d: dict) -> dict:
    return {"p50": d.get("p50"), "p99": d.get("p99")}


def run(args) -> int:
    from repc_companion.cli import UserError

    try:
        if args.log:
            Path(args.log).parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="repc-demo-") as tmp:
            summary = fly(args, Path(tmp))
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    except RuntimeError as exc:
        print(f"repc-companion demo: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"scenario {args.scenario}, controller {args.controller}, seed {args.seed}: "
              f"{summary['controlled_s']} s controlled ({summary['sim_s']} s simulated in "
              f"{summary['wall_s']} s wall)")
        for k in ("violations", "violating_steps", "max_violation", "tracking_rms_m",
                  "db_size", "hits", "misses", "intermediate_steps_per_lap", "query_us",
                  "cycle_us", "deadline_misses", "model_error_ratio_max", "final_state"):
            print(f"  {k:28s} {summary[k]}")
    if summary["final_state"] != "done":
        print(f"repc-companion demo: the flight did not complete (final state "
              f"{summary['final_state']}): {summary['stop_reason'] or 'no reason recorded'}",
              file=sys.stderr)
        return 1
    return 0
