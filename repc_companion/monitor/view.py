"""The monitor's view model (pure): telemetry items folded into a :class:`MonitorState`.

Items are the tuples of ``repc_companion.telemetry.subscriber`` (``("sample", channel,
payload_bytes, t_rx)``, ``("alive", bool, t_rx)``, ``("snapshot", payload | None,
error | None, t_rx)``, ``("recent_events", payload | None, error | None, t_rx)``); ``t_rx``
is the consumer's monotonic clock. The ``recent_events`` answer (the daemon's last events)
is merged into the live ones without duplicates, in arrival order, so a monitor that joined
late shows what it missed. What belongs to one daemon run (its clock, messages, database,
cycles, events) is forgotten when the daemon's token comes back after it was lost, or its
clock goes back (a new daemon: its clock starts at 0); ``restarts`` counts that, so the
command asks the new run's ``db/snapshot`` and ``events/recent``. A payload that is not
repc.v1 JSON of the channel's type, or whose fields have the wrong shape, is counted in
``malformed`` and otherwise ignored: :func:`fold` never raises on input.
"""

from __future__ import annotations

import collections
import json
import math
from dataclasses import dataclass, field

from repc_companion.telemetry.schema import parse

#: channel -> payload type it must carry
CHANNEL_TYPES = {"state": "state", "control": "control", "tube": "tube", "db": "db",
                 "events": "event"}
WINDOW = 500   # control cycles kept for hit rate and p50/p99
#: A message this much (s) older than the daemon's clock so far comes from a new daemon run.
#: One daemon's telemetry clock never goes back (it is the autopilot's, kept non-decreasing);
#: a new daemon's starts at 0.0 until it sees the autopilot.
CLOCK_BACKSTEP_S = 1.0


def _vec(v, n: int) -> list[float] | None:
    """A list of n numbers (None -> NaN) or None; ValueError on anything else."""
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != n:
        raise ValueError("bad vector")
    return [math.nan if x is None else float(x) for x in v]


def _num(v) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError("bad number")
    return float(v)


def percentile(xs, q: float) -> float | None:
    """Nearest-rank percentile of finite values (None when there are none)."""
    vals = sorted(x for x in xs if x is not None and math.isfinite(x))
    if not vals:
        return None
    k = min(len(vals) - 1, max(0, math.ceil(q / 100.0 * len(vals)) - 1))
    return vals[k]


@dataclass
class MonitorState:
    """Everything the screen shows. ``alive``: None (unknown), True, False (LOST)."""

    vehicle_id: str
    endpoint: str = ""
    started_s: float | None = None          # consumer clock at start
    alive: bool | None = None
    alive_changed_s: float | None = None
    ever_alive: bool = False
    counts: collections.Counter = field(default_factory=collections.Counter)
    malformed: int = 0
    malformed_by: collections.Counter = field(default_factory=collections.Counter)
    last_rx_s: dict[str, float] = field(default_factory=dict)     # channel -> t_rx
    daemon_t_s: float | None = None
    state: dict | None = None
    control: dict | None = None
    tube: dict | None = None
    db: dict | None = None                                       # size, capacity, revision
    snapshot: dict | None = None                                 # size, revision, entries
    snapshot_error: str | None = None
    snapshot_rx_s: float | None = None
    events: collections.deque = field(default_factory=lambda: collections.deque(maxlen=6))
    recent_rx_s: float | None = None                             # events/recent answered
    # the newest noise_source event: (t_s, the source's message or None); it outlives the
    # six events shown, and one answered by events/recent counts the same as a live one
    noise_report: tuple[float, str | None] | None = None
    cycles: collections.deque = field(default_factory=lambda: collections.deque(maxlen=WINDOW))
    hits_total: int = 0
    misses_total: int = 0
    restarts: int = 0          # daemon runs after the first one seen (see new_daemon_run)

    @property
    def found(self) -> bool:
        """The daemon has shown up: its token, or any valid message."""
        return self.ever_alive or bool(sum(self.counts.values()))

    def hit_rate(self) -> float | None:
        if not self.cycles:
            return None
        return sum(1 for _, _, h in self.cycles if h) / len(self.cycles)

    def times_us(self, which: str) -> tuple[float | None, float | None]:
        """(p50, p99) of "query" or "cycle" microseconds over the window."""
        i = 0 if which == "query" else 1
        xs = [c[i] for c in self.cycles]
        return percentile(xs, 50), percentile(xs, 99)


def _state(m: dict) -> dict:
    return {"t_s": _num(m.get("t_s")), "pos": _vec(m.get("pos_ned_m"), 3),
            "vel": _vec(m.get("vel_ned_m_s"), 3), "cov": _vec(m.get("cov_diag"), 6),
            "cov_source": str(m.get("cov_source", "")),
            "vo": int(m["vo_quality_pct"]) if isinstance(m.get("vo_quality_pct"), int) else None,
            "age_s": _num(m.get("age_s")), "noise": _vec(m.get("meas_noise_diag"), 6),
            "noise_source": str(m.get("meas_noise_source", ""))}


def _control(m: dict) -> dict:
    idx = m.get("controller_index")
    if not isinstance(idx, int) or isinstance(idx, bool):
        raise ValueError("bad controller_index")
    lap = m.get("lap")
    return {"t_s": _num(m.get("t_s")), "index": idx, "hit": bool(m.get("hit")),
            "query_us": _num(m.get("query_us")), "cycle_us": _num(m.get("cycle_us")),
            "mode": str(m.get("mode", "")), "status": str(m.get("status", "")),
            "u": _vec(m.get("u_ned_m_s2"), 3), "thrust": _num(m.get("thrust_norm")),
            "ref_pos": _vec(m.get("setpoint_pos_ned_m"), 3),
            "ref_vel": _vec(m.get("setpoint_vel_ned_m_s"), 3),
            "lap": lap if isinstance(lap, int) and not isinstance(lap, bool) else None,
            "model_error": _vec(m.get("model_error_ratio"), 3)}


def _tube(m: dict) -> dict:
    dx = m.get("delta_x")
    if not isinstance(dx, list) or not dx or not all(isinstance(r, list) for r in dx):
        raise ValueError("bad delta_x")
    rows = [_vec(r, len(r)) for r in dx]
    width = min(len(r) for r in rows)
    k0 = rows[0][:6]
    mx = [max((r[i] for r in rows if math.isfinite(r[i])), default=math.nan)
          for i in range(min(6, width))]
    return {"t_s": _num(m.get("t_s")), "k0": k0, "max": mx, "alpha": _num(m.get("alpha")),
            "horizon": m.get("horizon") if isinstance(m.get("horizon"), int) else None}


def _db(m: dict) -> dict:
    size = m.get("size")
    if not isinstance(size, int):
        raise ValueError("bad size")
    return {"size": size, "capacity": m.get("capacity"), "revision": m.get("revision"),
            "entries": len(m.get("entries") or [])}


def _event(m: dict) -> dict:
    e = {"t_s": _num(m.get("t_s")), "kind": str(m.get("kind", "")),
         "severity": str(m.get("severity", "")), "message": str(m.get("message", ""))}
    if e["kind"] == "noise_source":
        data = m.get("data")
        msg = data.get("message") if isinstance(data, dict) else None
        e["source_message"] = msg if isinstance(msg, str) and msg else None
    return e


def _note_noise_report(st: MonitorState, e: dict) -> None:
    """Keep the newest ``noise_source`` event's message (which one the position source
    sends, e.g. ODOMETRY or VISION_POSITION_ESTIMATE; None when V left the source)."""
    if e["kind"] != "noise_source" or e["t_s"] is None:
        return
    if st.noise_report is None or e["t_s"] >= st.noise_report[0]:
        st.noise_report = (e["t_s"], e.get("source_message"))


def _merge_events(st: MonitorState, history: list[dict]) -> None:
    """``history`` (the daemon's answer, oldest first) followed by the live events it does not
    hold (published after it answered), each once: arrival order, never the daemon's t_s (a
    daemon's start-up events carry t_s 0.0, sorted they would land before older ones)."""
    pending = collections.Counter((e["t_s"], e["kind"], e["message"]) for e in history)
    later = []
    for e in st.events:
        key = (e["t_s"], e["kind"], e["message"])
        if pending[key]:
            pending[key] -= 1
        else:
            later.append(e)
    st.events.clear()
    st.events.extend([*history, *later])          # the deque keeps the newest maxlen


#: What belongs to one daemon run; kept across runs: the vehicle, the endpoint, liveliness,
#: message and malformed counts, arrival times.
_PER_RUN = ("daemon_t_s", "state", "control", "tube", "db", "snapshot", "snapshot_error",
            "snapshot_rx_s", "recent_rx_s", "noise_report", "hits_total", "misses_total")


def new_daemon_run(st: MonitorState) -> None:
    """Forget the previous daemon run (its clock, messages, database, cycles and events) and
    count a restart, so that the consumer asks the new run's snapshot and events."""
    fresh = MonitorState(st.vehicle_id)
    for name in _PER_RUN:
        setattr(st, name, getattr(fresh, name))
    st.events.clear()
    st.cycles.clear()
    st.restarts += 1


def _bad(st: MonitorState, what: str) -> None:
    st.malformed += 1
    st.malformed_by[what] += 1


def fold(st: MonitorState, item) -> MonitorState:
    """Apply one queue item to ``st`` (in place; returned for chaining). Never raises."""
    try:
        kind = item[0]
        if kind == "alive":
            _, up, t = item
            if st.alive is False and up:      # back after it was lost: maybe another daemon
                new_daemon_run(st)
            if st.alive is not bool(up):
                st.alive, st.alive_changed_s = bool(up), float(t)
            st.ever_alive = st.ever_alive or bool(up)
        elif kind == "snapshot":
            _, payload, err, t = item
            st.snapshot_rx_s = float(t)
            if payload is None:
                st.snapshot_error = str(err or "no reply")
            else:
                m = parse(payload)
                if m.get("type") != "db_snapshot":
                    raise ValueError("not a db_snapshot")
                st.snapshot, st.snapshot_error = _db(m), None
        elif kind == "recent_events":
            _, payload, err, t = item
            st.recent_rx_s = float(t)
            if payload is not None:       # an error reply (an older daemon): nothing to add
                m = parse(payload)
                if m.get("type") != "events_recent" or not isinstance(m.get("events"), list):
                    raise ValueError("not an events_recent")
                history = [_event(e) for e in m["events"]]
                for e in history:
                    _note_noise_report(st, e)
                _merge_events(st, history)
        elif kind == "sample":
            _fold_sample(st, item)
        else:
            _bad(st, "item")
    except Exception:
        what = item[1] if isinstance(item, tuple) and len(item) > 1 and item[0] == "sample" \
            else "item"
        _bad(st, str(what) if isinstance(what, str) else "item")
    return st


def _fold_sample(st: MonitorState, item) -> None:
    _, channel, payload, t = item
    try:
        m = parse(payload)
    except (ValueError, UnicodeDecodeError, json.JSONDecodeError, TypeError):
        _bad(st, channel)
        return
    want = CHANNEL_TYPES.get(channel)
    if want is None:                          # another key under the vehicle: ignore
        return
    if m.get("type") != want:
        _bad(st, channel)
        return
    try:
        parsed = {"state": _state, "control": _control, "tube": _tube, "db": _db,
                  "events": _event}[channel](m)
    except (ValueError, TypeError, KeyError, OverflowError):
        _bad(st, channel)
        return
    t_s = parsed.get("t_s")
    if t_s is not None and st.daemon_t_s is not None and t_s < st.daemon_t_s - CLOCK_BACKSTEP_S:
        new_daemon_run(st)
    st.counts[channel] += 1
    st.last_rx_s[channel] = float(t)
    if t_s is not None:
        st.daemon_t_s = max(st.daemon_t_s or -math.inf, t_s)
    if channel == "control":
        st.control = parsed
        st.cycles.append((parsed["query_us"], parsed["cycle_us"], parsed["hit"]))
        if parsed["hit"]:
            st.hits_total += 1
        else:
            st.misses_total += 1
    elif channel == "events":
        st.events.append(parsed)
        _note_noise_report(st, parsed)
    else:
        setattr(st, channel, parsed)
