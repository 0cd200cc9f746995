"""`repc-companion preflight --config PATH`: is this vehicle ready for the daemon?

Run it on the companion computer with the daemon stopped (it opens the daemon's MAVLink port
and Zenoh endpoint). It checks what the daemon depends on, with the daemon's own settings and
code, and prints one verdict per check (``service.preflight``):

* this machine: the compiled kernels, the experience database (its directory writable, the
  file loads for this controller), the flight log's directory and free space, the Zenoh
  session;
* the autopilot: its heartbeat and flavour, armed state and mode, the parameters the
  supervisor requires, the state stream's rate and largest gap over ``--window`` seconds, the
  newest estimate (finite, covariance usable, attitude sent, no estimator reset), the
  takeoff from there (the mission's start above the vehicle), and where the measurement
  noise V would come from (the position source or the autopilot).

It never commands the vehicle. It sends what the daemon sends before it flies: its heartbeat,
PARAM_REQUEST_READ of the required parameters, SET_MESSAGE_INTERVAL for the state stream (as
the daemon would; the autopilot keeps that rate until it reboots) and, with ``loop.trigger:
state``, the daemon's no-op tick on each state sample (every field ignored: an autopilot
ignores it, a lockstep simulator's time runs on it). Exit 0: ready (warnings allowed); 1: a
check failed; 2: a mistake in the settings or arguments.
"""

from __future__ import annotations

import asyncio
import errno
import json
import math
import os
import shutil
import time
from pathlib import Path

from repc_companion.service import preflight as pf

HEARTBEAT_WAIT_S = 5.0
WINDOW_S = 2.0
TELEMETRY_WAIT_S = 3.0
_COMMAND_WAIT_S = 1.0


def add_arguments(p) -> None:
    p.add_argument("--config", required=True, help="the daemon's YAML settings")
    p.add_argument("--window", type=float, default=WINDOW_S,
                   help=f"seconds to watch the state stream (default {WINDOW_S:g})")
    p.add_argument("--timeout", type=float, default=HEARTBEAT_WAIT_S,
                   help=f"seconds to wait for the autopilot's heartbeat (default "
                        f"{HEARTBEAT_WAIT_S:g})")
    p.add_argument("--json", action="store_true", help="print the checks as one JSON object")


def run(args) -> int:
    from repc_companion.cli import UserError
    from repc_companion.config import ConfigError, load_settings

    for flag, value in (("--window", args.window), ("--timeout", args.timeout)):
        if not (value > 0 and value < 3600):
            raise UserError(f"{flag} must be in (0, 3600) s, got {value:g}")
    try:
        settings = load_settings(args.config)
    except ConfigError as exc:
        raise UserError(str(exc)) from None
    try:
        checks = asyncio.run(gather(settings, args.window, args.timeout))
    except KeyboardInterrupt:
        print("repc-companion preflight: interrupted")
        return 130
    s = settings
    if args.json:
        print(json.dumps({"config": str(args.config), "vehicle": s.vehicle.id,
                          "verdict": pf.overall(checks), "ready": pf.exit_code(checks) == 0,
                          "checks": [c.as_dict() for c in checks]}))
    else:
        print(pf.render(checks, f"repc-companion preflight {args.config}: vehicle "
                                f"{s.vehicle.id}, {s.supervisor.autopilot} on {s.link.url}"))
    return pf.exit_code(checks)


async def gather(settings, window_s: float, heartbeat_wait_s: float) -> list[pf.Check]:
    """Every check, in the order printed. The Zenoh session opens while the link is watched."""
    from repc_companion.telemetry.publisher import TelemetryPublisher

    checks = [pf.check_kernels(kernel_reasons()), database_check(settings), log_check(settings)]
    t0 = time.monotonic()
    pub = TelemetryPublisher(settings.telemetry)
    try:
        link_checks = await observe_autopilot(settings, window_s, heartbeat_wait_s)
        pub.wait_ready(max(0.0, TELEMETRY_WAIT_S - (time.monotonic() - t0)))
        t = settings.telemetry
        checks.append(pf.check_telemetry(t.enabled, t.mode,
                                         [*t.listen_endpoints, *t.connect_endpoints],
                                         pub.state, pub.error))
    finally:
        pub.close()
    return checks + link_checks


# ---------------------------------------------------------------------- this machine

def kernel_reasons() -> dict[str, str]:
    """Kernel -> why its fallback runs ("" when the compiled one does)."""
    from repc_companion.adaptation import kernels as adaptation
    from repc_companion.control import kernels as control
    from repc_companion.link import odometry_native as link
    from repc_companion.service import estimate_native as service
    from repc_companion.vehicle import setpoint_native as vehicle

    return {name: mod.why_not_compiled() for name, mod in (
        ("control", control), ("adaptation", adaptation), ("link", link),
        ("vehicle", vehicle), ("service", service))}


def directory_problem(path: Path) -> tuple[str, int | None]:
    """Why a file at ``path`` could not be written ("" when it can) and the free bytes
    there. Nothing is created: the nearest existing ancestor of its directory is checked
    (the daemon creates the missing ones)."""
    d = path.parent
    while not d.exists() and d != d.parent:
        d = d.parent
    if not d.is_dir():
        return f"{d} is not a directory", None
    if path.exists() and not path.is_file():
        return "exists and is not a file", None
    if not os.access(d, os.W_OK | os.X_OK):
        return f"{d} is not writable by uid {os.geteuid()}", None
    if path.exists() and not os.access(path, os.W_OK):
        return f"not writable by uid {os.geteuid()}", None
    return "", shutil.disk_usage(d).free


def database_check(settings) -> pf.Check:
    """The experience database: its directory, and the file loaded as the daemon would
    (without moving a bad one aside)."""
    from repc_companion.control.database import ExperienceDatabase
    from repc_companion.control.persistence import (
        DatabaseFileError,
        load_database,
        problem_signature,
    )

    path = settings.database_path
    problem, _free = directory_problem(path)
    entries, error = None, ""
    if not problem and path.is_file():
        try:
            entries = load_database(path, ExperienceDatabase(settings.controller.capacity),
                                    problem_signature(settings.controller))
        except (DatabaseFileError, OSError) as exc:
            error = str(exc)
    return pf.check_database(str(path), problem, entries, error)


def log_check(settings) -> pf.Check:
    if not settings.log.path:
        return pf.Check("flight log", pf.PASS, "none (log.path null)")
    path = Path(settings.log.path)
    problem, free = directory_problem(path)
    return pf.check_directory("flight log", "log.path", str(path), problem, free,
                              pf.LOG_FREE_WARN_BYTES)


# ---------------------------------------------------------------------- the autopilot

def _open_error(exc: OSError) -> str:
    text = exc.strerror or str(exc)
    if exc.errno == errno.EADDRINUSE:
        text += " (is the daemon running? systemctl stop repc-companion)"
    return text


async def observe_autopilot(settings, window_s: float, heartbeat_wait_s: float):
    """Open the link as the daemon does, watch the autopilot, close it; the link's checks."""
    from repc_companion.link.connection import MavlinkConnection
    from repc_companion.link.signing import SigningKeyError

    s = settings
    lk = s.link
    try:
        conn = MavlinkConnection(lk.url, lk.source_system, source_component=lk.source_component,
                                 signing_key_path=lk.signing_key,
                                 target_system=lk.target_system)
    except SigningKeyError as exc:
        return [pf.check_link(lk.url, str(exc))]
    try:
        await conn.open()
    except OSError as exc:
        return [pf.check_link(lk.url, _open_error(exc))]
    except ModuleNotFoundError as exc:      # pymavlink opens serial ports with pyserial
        if exc.name != "serial":
            raise
        return [pf.check_link(lk.url, "a serial link needs pyserial (pip install pyserial)")]
    try:
        return await _watch(s, conn, window_s, heartbeat_wait_s)
    finally:
        await conn.close()


async def _watch(s, conn, window_s: float, heartbeat_wait_s: float) -> list[pf.Check]:
    from repc_companion.link.state_source import StateSource

    source = StateSource.from_settings(s)
    lockstep = s.loop.trigger == "state"
    cap = int(window_s * 4 * max(s.link.odometry_rate_hz, 100.0)) + 10
    stamps: list[float] = []        # the samples' time_usec (s)
    arrivals: list[float] = []      # their arrival (monotonic s)
    recording = ticking = False

    def on_state(value, t_rx: float) -> None:
        if recording and len(arrivals) < cap:
            stamps.append(value.time_usec * 1e-6)
            arrivals.append(t_rx)
        if ticking:
            conn.send_lockstep_tick()

    conn.subscribe(source.marker, on_state)
    hb = await conn.wait_autopilot(heartbeat_wait_s)
    checks = [pf.check_link(s.link.url, "")]
    sup = s.supervisor
    if hb is None:
        return [*checks, pf.check_autopilot(None, sup.autopilot, heartbeat_wait_s,
                                            counters=conn.counters.as_dict())]
    checks.append(pf.check_autopilot(hb.flavour, sup.autopilot, heartbeat_wait_s,
                                     hb.src_system, hb.armed, hb.mode_name))
    if hb.flavour != sup.autopilot:
        return checks      # another flavour's mode numbers: it is sent nothing more
    checks.append(pf.check_start(s.loop.start, hb.armed))
    if lockstep:          # as the daemon does before it commands (a lockstep plant steps on it)
        ticking = True
        conn.send_lockstep_tick()
    acks, round_trips = [], []
    for msg_id, rate_hz in source.message_intervals():
        t_sent = time.monotonic()
        ack = await conn.request_message_interval(msg_id, rate_hz, timeout_s=_COMMAND_WAIT_S)
        acks.append(None if ack is None else ack.result)
        if ack is not None:
            round_trips.append(time.monotonic() - t_sent)
    params = None if sup.param_check == "off" else asyncio.create_task(conn.read_params(
        sup.required_params, sup.autopilot, timeout_s=sup.param_timeout_s,
        retries=sup.param_retries))       # as the daemon reads them
    first = source.latest(conn)
    recording = True
    await asyncio.sleep(window_s)
    recording = False
    values = await params if params is not None else None
    last = source.latest(conn)
    checks.append(pf.check_round_trip(round_trips))
    checks += pf.check_params(sup.param_check, sup.autopilot, values)
    message = "ODOMETRY" if source.kind == "odometry" else "LOCAL_POSITION_NED"
    checks.append(pf.check_state_stream(
        message, pf.stream_stats(stamps), pf.stream_stats(arrivals), window_s,
        s.link.odometry_rate_hz, sup.state_timeout_s, sup.heartbeat_clock,
        pf.ack_text(acks[0]), conn.last_error))
    odom = None if last is None else last.value
    resets = None if first is None or last is None else (first.value.reset_counter,
                                                         odom.reset_counter)
    checks.append(pf.check_estimate(odom, resets, source.cov_source))
    if odom is not None and math.isfinite(float(odom.pos_ned_m[2])):
        checks.append(_takeoff_check(s, float(odom.pos_ned_m[2])))
    if last is not None:
        checks.append(_noise_check(s, conn, last, window_s))
    return checks


def _takeoff_check(s, vehicle_z_m: float) -> pf.Check:
    """The takeoff the daemon would fly from the vehicle's estimated height."""
    from repc_companion.service.cycle import takeoff_refusal

    start_z = float(s.mission.start_ned_m[2])
    return pf.check_takeoff(takeoff_refusal(start_z, vehicle_z_m), start_z, vehicle_z_m)


def _noise_check(s, conn, sample, window_s: float) -> pf.Check:
    """V as the daemon's cycle of the newest state ``sample`` would take it: the position
    source's (fresh at that sample's arrival), else the state's own."""
    from repc_companion.link.measurement_noise import (
        measurement_noise_from_odometry,
        measurement_noise_from_source,
    )
    from repc_companion.link.position_source import PositionSourceReader

    lk = s.link
    reader = PositionSourceReader(lk.vo_component_id, lk.vo_max_age_s, lk.vo_system_id)
    vo = reader.latest(conn, sample.t_rx_s)
    noise = None if vo is None else measurement_noise_from_source(vo, s.noise)
    seen = reader.message if noise is not None else ""
    if noise is None:
        noise = measurement_noise_from_odometry(sample.value, s.noise)
    system = lk.vo_system_id if lk.vo_system_id is not None else conn.target_system
    return pf.check_noise_source(lk.vo_component_id, system, seen, noise.V, noise.pos_source,
                                 noise.vel_source, window_s)
