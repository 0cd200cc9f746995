"""`repc-companion demo`: fly a bundled scenario with the plant and the daemon as separate
processes on loopback, then summarize the flight from the plant's truth log.

Lockstep by default (the plant advances one period per setpoint, so the flight is fast and
reproducible for a seed); ``--realtime`` runs both on the wall clock.

The options that can only fail at the end (``--log``, ``--state-dir``) are checked before the
flight. A SIGTERM, SIGHUP or SIGINT stops both children (by PID) and removes the temporary
directory; the exit code is then 128 + the signal's number. The demo succeeds (exit 0) only
when the mission was flown to its end: the supervisor's stop reason is ``mission_complete``
and the vehicle was seen landed and disarmed (final state ``done``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from repc_companion.config import ConfigError, build_settings, load_yaml, merge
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
            node[leaf] = load_yaml(value)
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
                 "realtime_priority": 20 if realtime else 0,
                 # lockstep: a new controller's solve merged the cycle after it was asked
                 # for, however loaded the machine (seeded flights reproduce exactly)
                 "solve_latency_cycles": 0 if realtime else 1},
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


class Terminated(BaseException):
    """The demo got one of :attr:`SignalGuard.SIGNALS`, raised in its main thread (a
    BaseException, as KeyboardInterrupt: no ``except Exception`` on the way swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class SignalGuard:
    """While entered (main thread only; elsewhere a no-op): the first SIGTERM, SIGHUP or
    SIGINT raises :class:`Terminated`, later ones are ignored (the cleanup the first one
    starts runs to its end). Inside :meth:`held` the raise waits until the block is left, so
    that a child started there has its handle kept and a cleanup there is not cut short."""

    SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)

    def __init__(self):
        self.received: int | None = None
        self._holding = 0
        self._raised = False
        self._previous: dict = {}

    def __enter__(self) -> SignalGuard:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handler) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}

    def _handler(self, signum, _frame) -> None:
        if self.received is None:
            self.received = signum
            self._raise_pending()

    def _raise_pending(self) -> None:
        if self.received is not None and not self._holding and not self._raised:
            self._raised = True
            raise Terminated(self.received)

    @contextlib.contextmanager
    def held(self):
        self._holding += 1
        try:
            yield
        finally:
            self._holding -= 1
            self._raise_pending()


def _held(guard: SignalGuard | None):
    return guard.held() if guard is not None else contextlib.nullcontext()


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
             timeout_s: float, guard: SignalGuard | None = None) -> tuple[int | None, float]:
    """Start the daemon (``cfg_path``) and the plant (``sim_cmd``), wait up to ``timeout_s``
    for the daemon to exit, stop both (by PID), also when an exception (a signal through
    ``guard``) ends the wait. (daemon exit code or None on the timeout, wall s); the
    outputs go to ``workdir``/daemon.log and sim.log."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    daemon_cmd = [sys.executable, "-m", "repc_companion", "run", "--config", str(cfg_path),
                  "--summary", str(summary_path)]
    t0 = time.monotonic()
    children: list[subprocess.Popen] = []
    with open(workdir / "daemon.log", "wb") as dlog, open(workdir / "sim.log", "wb") as slog:
        try:
            with _held(guard):          # no child started without its handle kept
                children.append(subprocess.Popen(daemon_cmd, stdout=dlog,
                                                 stderr=subprocess.STDOUT, env=env))
                children.append(subprocess.Popen(sim_cmd, stdout=slog,
                                                 stderr=subprocess.STDOUT, env=env))
            try:
                rc = children[0].wait(timeout_s)
            except subprocess.TimeoutExpired:
                rc = None
        finally:
            with _held(guard):          # both stopped before a signal goes on
                for proc in children:
                    stop_process(proc)
    return rc, time.monotonic() - t0


def fly(args, workdir: Path, guard: SignalGuard | None = None) -> dict:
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
    rc, wall_s = run_pair(cfg_path, summary_path, sim_cmd, workdir, args.timeout, guard)
    if rc is None:
        why = f"did not finish within --timeout {args.timeout:g} s"
    elif rc != 0:
        why = f"did not finish cleanly (exit {rc})"
    elif not summary_path.exists():
        why = "exited without writing its summary"
    else:
        why = ""
    if why:
        tail = (workdir / "daemon.log").read_text(errors="replace").splitlines()[-15:]
        raise RuntimeError(f"the daemon {why}; its log:\n" + "\n".join(tail)
                           if tail else f"the daemon {why} (its log is empty)")
    return summarize(cfg, truth_path, workdir / "daemon.mcap", summary_path, wall_s,
                     Path(args.log) if args.log else None)


def summarize(cfg, truth_path, daemon_log, summary_path, wall_s, merged_path=None) -> dict:
    from repc_companion.telemetry.mcap_log import FLIGHT_METADATA, merge_logs, read_channels

    truth_ch = read_channels(truth_path)
    truth = next((v for k, v in truth_ch.items() if k.endswith("/truth")), [])
    dch = read_channels(daemon_log)
    control = next((v for k, v in dch.items() if k.endswith("/control")), [])
    daemon = json.loads(Path(summary_path).read_text())
    m = flight_metrics(truth, control, cfg["constraints"]["vel_max_m_s"])
    if merged_path is not None:
        plant_events = {k: k.rsplit("/", 1)[0] + "/plant_events" for k in truth_ch
                        if k.endswith("/events")}
        merged_path = Path(merged_path)
        # Into a file next to it, renamed over it when whole: a crash or a signal midway
        # leaves the previous file (or none), never half a log.
        part = merged_path.with_name(f".{merged_path.name}.{os.getpid()}.partial")
        try:
            merge_logs(part, [daemon_log, truth_path], renames=[None, plant_events],
                       metadata={FLIGHT_METADATA: {"config": json.dumps(cfg)}})
            os.replace(part, merged_path)
        except OSError as exc:
            raise RuntimeError(f"could not write the flight log {merged_path}: "
                               f"{exc.strerror or exc}") from None
        finally:
            with contextlib.suppress(OSError):
                part.unlink()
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


def flight_completed(summary: dict) -> bool:
    """The mission flown to its end: the supervisor stopped because it was complete
    (``mission_complete``, LANDING -> STOPPED), then saw the vehicle landed and disarmed
    (DONE). A heartbeat lost or a hand-back also ends in DONE once the vehicle is down, and
    a daemon stopped by a signal exits 0 in whatever state it was in: neither is a finished
    flight."""
    return (summary.get("final_state") == "done"
            and str(summary.get("stop_reason") or "").split(":", 1)[0] == "mission_complete")


def _writable_dir(path: Path, flag: str, shown) -> None:
    """``path`` is, or is made, a directory a file can be created in (UserError if not)."""
    from repc_companion.cli import UserError

    try:
        if path.exists() and not path.is_dir():
            what = "" if path.resolve() == Path(shown).resolve() else f"{path} is "
            raise UserError(f"{flag} {shown}: {what}not a directory")
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise UserError(f"{flag} {shown}: cannot write in {path}: "
                        f"{exc.strerror or exc}") from None


def check_args(args) -> None:
    """What would only fail after the flight, refused before it (UserError, one line).
    ``args.log`` becomes the resolved path the merged log is written to."""
    from repc_companion.cli import UserError

    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UserError(f"--timeout must be > 0 s, got {args.timeout:g}")
    if args.log:
        log = Path(args.log).resolve()
        if log.is_dir():
            raise UserError(f"--log {args.log}: is a directory (give the file to write, "
                            f"e.g. {Path(args.log) / 'flight.mcap'})")
        if log.exists() and not log.is_file():
            raise UserError(f"--log {args.log}: not a regular file")
        _writable_dir(log.parent, "--log", args.log)
        args.log = str(log)
    if args.state_dir:
        _writable_dir(Path(args.state_dir), "--state-dir", args.state_dir)


def run(args) -> int:
    from repc_companion.cli import UserError

    check_args(args)
    guard = SignalGuard()
    try:
        with guard:
            tmp = None
            try:
                with guard.held():        # made, then removed whatever comes
                    tmp = Path(tempfile.mkdtemp(prefix="repc-demo-"))
                summary = fly(args, tmp, guard)
            finally:
                with guard.held():
                    if tmp is not None:
                        shutil.rmtree(tmp, ignore_errors=True)
    except Terminated as exc:
        print(f"repc-companion demo: stopped by {exc}: the daemon and the plant were stopped, "
              "the flight discarded", file=sys.stderr)
        return 128 + exc.signum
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
                  "cycle_us", "deadline_misses", "model_error_ratio_max", "final_state",
                  "stop_reason"):
            print(f"  {k:28s} {summary[k]}")
    if not flight_completed(summary):
        print(f"repc-companion demo: the mission was not completed (final state "
              f"{summary['final_state']}, stopped by "
              f"{summary['stop_reason'] or 'no reason recorded'})", file=sys.stderr)
        return 1
    return 0
