"""Preflight verdicts (pure): what ``repc-companion preflight`` observed -> pass / warn / fail.

Each function judges one thing the daemon depends on and returns a :class:`Check` whose message
names what was seen and, when it is not right, what to change. ``preflight_command`` does the
observing (the link, the disk, Zenoh); nothing here does I/O, so every verdict is tested with
plain values.

A ``fail`` is what would keep the daemon from flying or make it fly wrongly (no autopilot, the
other flavour, a parameter that is refused, no state stream, a state the loop cannot use, a
directory it cannot write); a ``warn`` is what it flies with, at a cost the operator should know
(a slow stream, the estimator's posterior as the measurement noise, the numpy fallbacks).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from repc_companion.service.supervisor import ParamCheck, judge_params

PASS, WARN, FAIL = "pass", "warn", "fail"
_RANK = {PASS: 0, WARN: 1, FAIL: 2}

#: Below this fraction of ``link.odometry_rate_hz`` the state stream is a warning.
RATE_WARN_FRACTION = 0.9
#: Free space below this (bytes) in the flight log's file system is a warning.
LOG_FREE_WARN_BYTES = 200 * 1024 * 1024


@dataclass(frozen=True, slots=True)
class Check:
    """One verdict: ``name`` (what was checked), ``verdict`` (pass, warn or fail), ``message``."""

    name: str
    verdict: str
    message: str

    def as_dict(self) -> dict:
        return {"name": self.name, "verdict": self.verdict, "message": self.message}


def overall(checks: Iterable[Check]) -> str:
    """The worst verdict (pass when there is none)."""
    return max((c.verdict for c in checks), key=_RANK.__getitem__, default=PASS)


def exit_code(checks: Iterable[Check]) -> int:
    """0: ready to fly (warnings allowed); 1: a check failed."""
    return 1 if overall(checks) == FAIL else 0


def render(checks: Sequence[Check], header: str) -> str:
    """The terminal report: the header, one line per check, the verdict."""
    width = max((len(c.name) for c in checks), default=0)
    lines = [header]
    lines += [f"  {c.verdict:4}  {c.name:<{width}}  {c.message}" for c in checks]
    n_fail = sum(c.verdict == FAIL for c in checks)
    n_warn = sum(c.verdict == WARN for c in checks)
    warn = f" ({n_warn} warning{'s' * (n_warn != 1)})" if n_warn else ""
    if n_fail:
        lines.append(f"NOT ready to fly: {n_fail} check{'s' * (n_fail != 1)} failed{warn}")
    else:
        lines.append(f"ready to fly{warn}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- this machine

def check_kernels(reasons: dict[str, str]) -> Check:
    """``reasons``: kernel -> why its Python/numpy fallback runs ("" when compiled)."""
    slow = {k: r for k, r in reasons.items() if r}
    if not slow:
        return Check("kernels", PASS, f"compiled ({', '.join(reasons)})")
    listed = "; ".join(f"{k}: {r}" for k, r in slow.items())
    return Check("kernels", WARN, f"the numpy/Python fallback runs for {listed} (slower "
                 "cycles; reinstall with a C compiler: pip install --force-reinstall .)")


def check_directory(name: str, setting: str, path: str, problem: str,
                    free_bytes: int | None = None, free_warn_bytes: int = 0) -> Check:
    """A file the daemon writes at ``path`` (the setting ``setting``): ``problem`` is why its
    directory cannot be written ("" when it can), ``free_bytes`` the space left there."""
    if problem:
        return Check(name, FAIL, f"{setting} {path}: {problem}")
    free = "" if free_bytes is None else f", {free_bytes / 2**20:.0f} MiB free"
    if free_bytes is not None and free_bytes < free_warn_bytes:
        return Check(name, WARN, f"{setting} {path}: writable, only {free_bytes / 2**20:.0f} "
                     f"MiB free (below {free_warn_bytes / 2**20:.0f} MiB)")
    return Check(name, PASS, f"{setting} {path}: writable{free}")


def check_database(path: str, problem: str, entries: int | None, loaded_error: str) -> Check:
    """The experience database: ``problem`` (its directory not writable), ``entries`` loaded
    from the file (None: no file yet) or ``loaded_error`` (the file is not usable: the daemon
    would move it aside and start empty)."""
    if problem:
        return Check("database", FAIL, f"persistence.path {path}: {problem}")
    if loaded_error:
        return Check("database", WARN, f"{loaded_error}: the daemon will move it aside and "
                     "start with an empty database")
    if entries is None:
        return Check("database", PASS, f"{path}: no database yet, the daemon starts empty "
                     "(directory writable)")
    return Check("database", PASS, f"{path}: {entries} experience entries load")


def check_telemetry(enabled: bool, mode: str, endpoints: Sequence[str], state: str,
                    error: str) -> Check:
    """The Zenoh session the daemon publishes on: ``state`` of a publisher opened with the
    daemon's settings ("up", "degraded", "starting" when it did not come up in time)."""
    if not enabled:
        return Check("telemetry", PASS, "disabled (telemetry.enabled false)")
    where = f"zenoh {mode} {', '.join(endpoints) or '(no endpoint)'}"
    if state == "up":
        return Check("telemetry", PASS, f"{where}: session open")
    why = error or "did not open in time"
    return Check("telemetry", WARN, f"{where}: {why} (the daemon flies without telemetry; is "
                 "another process, e.g. the daemon, on this endpoint?)")


# ---------------------------------------------------------------------- the autopilot

#: MAV_RESULT of a COMMAND_ACK, by value
MAV_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported",
               4: "failed", 5: "in progress", 6: "cancelled"}


def ack_text(result: int | None) -> str:
    """How a command was answered: "accepted", "rejected (denied)", "not answered"."""
    if result is None:
        return "not answered"
    name = MAV_RESULTS.get(result, f"MAV_RESULT {result}")
    return name if result in (0, 5) else f"rejected ({name})"


def check_link(url: str, error: str) -> Check:
    if error:
        return Check("link", FAIL, f"link.url {url}: {error}")
    return Check("link", PASS, f"link.url {url}: open")


def no_heartbeat_hint(counters: dict) -> str:
    """What the link's counters (``LinkCounters.as_dict``) say when no autopilot heartbeat
    came: nothing at all, garbage, or messages refused by signing."""
    got, decoded = counters.get("received", 0), counters.get("decoded", 0)
    if counters.get("unsigned_refused", 0):
        return (f"{counters['unsigned_refused']} unsigned messages refused: link.signing_key "
                "is set, the autopilot does not sign (give it the same key)")
    if counters.get("bad_signature", 0):
        return (f"{counters['bad_signature']} messages with a wrong signature: the "
                "autopilot's key is not link.signing_key's")
    if got == 0:
        return ("nothing received: wiring, baud rate, the autopilot's MAVLink instance on "
                "this port, link.url")
    if decoded == 0 and counters.get("dropped_malformed", 0):
        return (f"{counters['dropped_malformed']} malformed frames and nothing readable: a "
                "wrong baud rate, or not MAVLink on this port")
    return (f"{got} messages received, none an autopilot's heartbeat of link.target_system "
            "(a GCS or another component only?)")


def check_autopilot(flavour: str | None, configured: str, waited_s: float, system: int = 0,
                    armed: bool = False, mode: str = "", counters: dict | None = None) -> Check:
    """The autopilot's heartbeat: ``flavour`` None when none came within ``waited_s``
    (``counters``, the link's, then say why)."""
    if flavour is None:
        return Check("autopilot", FAIL, f"no autopilot heartbeat in {waited_s:g} s; "
                     f"{no_heartbeat_hint(counters or {})}")
    state = f"system {system}, {'ARMED' if armed else 'disarmed'}, mode {mode or '?'}"
    if flavour != configured:
        return Check("autopilot", FAIL, f"the autopilot is {flavour} ({state}), "
                     f"supervisor.autopilot is {configured}: the daemon will not command it")
    return Check("autopilot", PASS, f"{flavour} ({state})")


def check_start(start: str, armed: bool | None) -> Check:
    """What starting the daemon will do (``loop.start``), given the vehicle's arming now
    (None: no autopilot of the configured flavour)."""
    if start == "auto":
        return Check("start", WARN, "loop.start auto: the daemon arms the vehicle and takes "
                     "off as soon as it runs (for SITL; set on_arm on a vehicle)")
    if armed:
        return Check("start", WARN, "loop.start on_arm, and the vehicle is ARMED now: the "
                     "daemon will not take it over; it starts on the next arming (disarm, "
                     "then arm on the ground)")
    return Check("start", PASS, "loop.start on_arm: the daemon commands nothing until the "
                 "pilot arms the vehicle")


def check_params(policy: str, autopilot: str, values: dict | None) -> list[Check]:
    """The parameter check of the supervisor (``judge_params``) under ``policy``
    (``supervisor.param_check``); ``values`` None when it was not run (off, or no autopilot).
    Its warnings are a check each."""
    if policy == "off":
        return [Check("parameters", WARN, "not checked (supervisor.param_check off)")]
    if values is None:
        return [Check("parameters", FAIL, "not read: no autopilot of the configured flavour")]
    v = judge_params(autopilot, values)
    if v.outcome == ParamCheck.FAILED:
        out = [Check("parameters", FAIL, v.message)]
    elif v.outcome == ParamCheck.NO_ANSWER:
        verdict = FAIL if policy == "require" else WARN
        out = [Check("parameters", verdict, f"{v.message} (supervisor.param_check {policy})")]
    else:
        out = [Check("parameters", PASS, v.message)]
    return out + [Check("parameters", WARN, w) for w in v.warnings]


#: A command's round trip above this (s) is a warning: a wired link answers within a few ms.
ROUND_TRIP_WARN_S = 0.02


def check_round_trip(round_trips_s: Sequence[float]) -> Check:
    """The link's latency from the commands' round trips (request -> COMMAND_ACK, s; the
    unanswered ones left out)."""
    if not round_trips_s:
        return Check("round trip", WARN, "no command was answered (COMMAND_ACK): the "
                     "autopilot ignores SET_MESSAGE_INTERVAL, or the link drops our messages")
    worst = max(round_trips_s)
    text = (f"command -> COMMAND_ACK {min(round_trips_s) * 1e3:.1f} ms, worst "
            f"{worst * 1e3:.1f} ms ({len(round_trips_s)} command"
            f"{'s' * (len(round_trips_s) != 1)})")
    if worst > ROUND_TRIP_WARN_S:
        return Check("round trip", WARN, f"{text}: above {ROUND_TRIP_WARN_S * 1e3:.0f} ms, "
                     "slow for a 100 Hz attitude loop (a telemetry radio or a congested "
                     "link? use a wired UART, USB or Ethernet link)")
    return Check("round trip", PASS, text)


@dataclass(frozen=True, slots=True)
class StreamStats:
    """Times of the state messages seen on one clock: ``count``, the span between the first
    and the last (s) and the largest gap between two (s; negative: the times went back)."""

    count: int
    span_s: float
    max_gap_s: float

    @property
    def rate_hz(self) -> float:
        return (self.count - 1) / self.span_s if self.count > 1 and self.span_s > 0 else 0.0


def stream_stats(times_s: Sequence[float]) -> StreamStats:
    """:class:`StreamStats` of arrival (or sample) times in s, in the order received."""
    if len(times_s) < 2:
        return StreamStats(len(times_s), 0.0, math.inf)
    gaps = [b - a for a, b in itertools.pairwise(times_s)]
    if min(gaps) < 0:
        return StreamStats(len(times_s), times_s[-1] - times_s[0], min(gaps))
    return StreamStats(len(times_s), times_s[-1] - times_s[0], max(gaps))


def check_state_stream(message: str, stamped: StreamStats, arrived: StreamStats,
                       window_s: float, rate_hz: float, state_timeout_s: float,
                       gap_clock: str, interval_ack: str, link_error: str = "") -> Check:
    """The state stream ``message`` (ODOMETRY or LOCAL_POSITION_NED) over ``window_s``, from
    the samples' own time stamps (``stamped``: the source's rate, whatever our scheduling)
    and their arrivals (``arrived``, monotonic s). The rate is the stamps' (the arrivals' when
    the stamps do not increase); the largest gap is on ``gap_clock`` (the supervisor's
    ``heartbeat_clock``: "wall" on a vehicle, "autopilot" against a lockstep simulator).
    ``rate_hz`` is what the daemon asks for (``link.odometry_rate_hz``), ``state_timeout_s``
    the supervisor's (a longer gap hands the vehicle back), ``interval_ack`` how the
    SET_MESSAGE_INTERVAL request was answered and ``link_error`` the link's last decode error
    (why samples may have been refused)."""
    asked = f"SET_MESSAGE_INTERVAL {rate_hz:g} Hz {interval_ack}"
    if arrived.count < 2:
        why = f"; the link's last error: {link_error}" if link_error else ""
        return Check("state stream", FAIL, f"{arrived.count} {message} from the autopilot in "
                     f"{window_s:g} s ({asked}){why}: the daemon has no state to fly on")
    stamps_ok = stamped.span_s > 0 and stamped.max_gap_s >= 0
    rate = stamped if stamps_ok else arrived
    gaps = arrived if gap_clock == "wall" or not stamps_ok else stamped
    note = "" if stamps_ok else "; its time stamps do not increase (time_usec)"
    text = (f"{message} {rate.rate_hz:.1f} Hz over {rate.span_s:.1f} s "
            f"({'time stamps' if stamps_ok else 'arrivals'}), largest gap "
            f"{gaps.max_gap_s * 1e3:.0f} ms ({'wall' if gaps is arrived else 'autopilot'} "
            f"clock; {asked}){note}")
    if gaps.max_gap_s > state_timeout_s:
        return Check("state stream", FAIL, f"{text}: a gap above supervisor.state_timeout_s "
                     f"{state_timeout_s:g} s hands the vehicle back")
    if rate.rate_hz < RATE_WARN_FRACTION * rate_hz or not stamps_ok:
        return Check("state stream", WARN, f"{text}: below the requested {rate_hz:g} Hz, the "
                     "loop flies on older states (raise the stream's rate on the autopilot)"
                     if stamps_ok else text)
    return Check("state stream", PASS, text)


def _sigma(cov) -> float:
    """Root-mean of the first three diagonal entries of a (6, 6) covariance."""
    d = [float(cov[i, i]) for i in range(3)]
    return math.sqrt(sum(d) / 3.0) if all(map(math.isfinite, d)) and min(d) >= 0 else math.nan


def check_estimate(odom, resets: tuple[int, int] | None, cov_source: str) -> Check:
    """The newest state sample ``odom`` (``codec.Odometry``, None: none came): finite, its
    covariance usable (otherwise the daemon flies with the conservative bound), the attitude
    sent; ``resets`` the first and last ``reset_counter`` seen."""
    if odom is None:
        return Check("estimate", FAIL, "no state sample")
    xs = [*odom.pos_ned_m.tolist(), *odom.vel_ned_m_s.tolist()]
    if not all(map(math.isfinite, xs)):
        return Check("estimate", FAIL, "position or velocity not finite (the estimator has "
                     "no solution: wait for it, check the position source)")
    pos = ", ".join(f"{v:+.2f}" for v in xs[:3])
    notes = []
    infos = (odom.pose_cov_info, odom.vel_cov_info)
    if odom.pose_cov is None or odom.vel_cov is None or not all(i.usable for i in infos):
        reason = "; ".join(i.reason for i in infos if i.reason) or "not sent"
        notes.append(f"covariance not usable ({reason}): the daemon flies with the "
                     "conservative bound (sigma_worst)")
        cov_text = ""
    else:
        cov_text = (f", sigma pos {_sigma(odom.pose_cov):.3f} m / vel "
                    f"{_sigma(odom.vel_cov):.3f} m/s from {cov_source}")
    if not all(map(math.isfinite, odom.q_wxyz.tolist())):
        notes.append("no attitude in the state: the thrust states use the commanded vector")
    if resets is not None and resets[0] != resets[1]:
        notes.append(f"the estimator reset during the check (reset_counter {resets[0]} -> "
                     f"{resets[1]})")
    text = f"NED position [{pos}] m{cov_text}"
    if notes:
        return Check("estimate", WARN, f"{text}; {'; '.join(notes)}")
    return Check("estimate", PASS, text)


def check_takeoff(refusal: str, start_z_m: float, vehicle_z_m: float) -> Check:
    """The climb from the vehicle's estimated height to the mission's start (NED z);
    ``refusal`` the daemon's reason to refuse it ("" when it would fly it)."""
    if refusal:
        return Check("takeoff", FAIL, f"the daemon would refuse to fly (takeoff_refused): "
                     f"{refusal}")
    return Check("takeoff", PASS, f"climb {vehicle_z_m - start_z_m:.2f} m from z = "
                 f"{vehicle_z_m + 0.0:+.2f} m to the mission's start at z = {start_z_m:+.2f} m")


def check_noise_source(component: int, system: int | None, seen: str, V,
                       pos_source: str, vel_source: str, window_s: float) -> Check:
    """Where the belief propagation's measurement noise V comes from: the position source
    (``link.vo_component_id`` ``component``) when ``seen`` names its message, else the
    autopilot's covariance. ``V`` (6, 6) the one the daemon would use now."""
    diag = [float(V[i, i]) for i in range(6)] if V is not None else []
    sig = (f"sigma pos {math.sqrt(max(diag[:3])):.3f} m ({pos_source}), vel "
           f"{math.sqrt(max(diag[3:])):.3f} m/s ({vel_source})") if diag else "no V"
    if seen:
        who = f"component {component}" + ("" if system is None else f" of system {system}")
        return Check("noise source", PASS, f"V from the position source ({who}, {seen}): {sig}")
    if component == 0:
        return Check("noise source", PASS, "no position source configured (link."
                     f"vo_component_id 0): V from the autopilot's covariance, {sig}")
    return Check("noise source", WARN, f"no report from the position source (component "
                 f"{component}) in {window_s:g} s: V falls back to the autopilot's covariance, "
                 f"the estimator's posterior rather than the sensor's noise: {sig}; set "
                 "link.vo_component_id to your VIO's component, or 0")
