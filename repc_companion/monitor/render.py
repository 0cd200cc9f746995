"""The monitor's screen (pure): :func:`render` turns a :class:`MonitorState` into text lines of
a fixed width, at most a given height (no curses); the command redraws them with ANSI codes
on a terminal.

Every line is a label and fields, the short key values and flags first (``STALE``, ``MISS``,
``W TOO SMALL``, the tracking error, where V comes from); a field that does not fit goes on
a continuation line, so nothing is cut (only a single word wider than the whole line)."""

from __future__ import annotations

import math

from .view import MonitorState

WIDTH = 80
MIN_WIDTH = 20
LABEL = 10                 # the label column ("mode      ")
SEP = "   "                # between fields
#: A channel not heard from for longer than this (s) is shown as stale.
STALE_S = {"state": 0.5, "control": 0.5, "tube": 1.0}
#: supervisor modes in which the tracking failsafe judges the error
TRACKING_MODES = frozenset({"takeoff", "mission"})


def _f(x, spec: str = "+.3f", none: str = "-") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return format(x, spec)


def _v(xs, spec: str = "+.3f", n: int = 3) -> str:
    if xs is None:
        return " ".join(["-"] * n)
    return " ".join(_f(x, spec) for x in xs[:n])


def _dur(a: float) -> str:
    a = max(0.0, a)
    return f"{a * 1e3:.0f} ms" if a < 1.0 else f"{a:.1f} s"


def _age(now: float, t: float | None) -> str:
    return "never" if t is None else _dur(now - t)


def _fit(line: str, width: int) -> str:
    return line[:width].ljust(width)


def _pieces(text: str, room: int) -> list[str]:
    """``text`` whole when it fits in ``room`` columns, else split at its spaces into pieces
    that do (a single word wider than ``room`` is cut into chunks of ``room``)."""
    if len(text) <= room:
        return [text]
    out, cur = [], ""
    for word in text.split():
        while len(word) > room:
            out += [cur] if cur else []
            out.append(word[:room])
            cur, word = "", word[room:]
        if cur and len(cur) + 1 + len(word) > room:
            out.append(cur)
            cur = ""
        cur = f"{cur} {word}" if cur else word
    return out + ([cur] if cur else [])


def _wrap(label: str, parts, width: int, sep: str = SEP, indent: str | None = None) -> list[str]:
    """``label`` then ``parts`` joined by ``sep``; a part that does not fit starts a
    continuation line (indented like the label unless ``indent`` is given)."""
    indent = " " * len(label) if indent is None else indent
    room = max(1, width - len(indent))
    lines, cur, empty = [], label, True
    for part in parts:
        for piece in _pieces(part, room):
            add = piece if empty else sep + piece
            if len(cur) + len(add) > width and cur != indent:
                lines.append(cur)
                cur, add = indent, piece
            cur += add
            empty = False
    return [*lines, cur]


def _row(name: str, parts, width: int, sep: str = SEP) -> list[str]:
    """One logical line: ``name`` in the label column, then the fields."""
    return _wrap(name.ljust(LABEL - 1) + " ", parts, width, sep)


def stale_s(st: MonitorState, channel: str, now_s: float) -> float | None:
    """How long ``channel`` has been silent (s) when that is longer than its STALE_S; None
    while it is fresh, never heard from, or not rated."""
    t = st.last_rx_s.get(channel)
    if t is None or channel not in STALE_S or now_s - t <= STALE_S[channel]:
        return None
    return now_s - t


def _stale_flag(st: MonitorState, now_s: float) -> list[str]:
    """``["STALE 2.0 s"]`` on the lines from the control message when it is old (the daemon
    stops sending it when it stops commanding, e.g. after landing or a hand-back)."""
    age = stale_s(st, "control", now_s)
    return [] if age is None else [f"STALE {_dur(age)}"]


def daemon_status(st: MonitorState, now_s: float) -> str:
    """"ALIVE", "LOST", "SEARCHING" or "NO TOKEN" (data but no liveliness token seen)."""
    if st.alive is True:
        return "ALIVE"
    if st.alive is False:
        return "LOST"
    return "NO TOKEN" if st.found else "SEARCHING"


def _quality(q: int | None) -> str:
    """MAVLink's quality as shown: -1 failed (or, from LOCAL_POSITION_NED, none sent),
    0 unknown, 1..100 percent; None: not in the message."""
    if q is None:
        return "-"
    return {-1: "failed/none", 0: "unknown"}.get(q, f"{q} %")


def _tracking_error(st: MonitorState, now_s: float) -> float | None:
    """Distance (m) of the estimate from the reference position (the supervisor's tracking
    failsafe compares it with supervisor.tracking_error_max_m, in TAKEOFF and MISSION); None
    when either is unknown or old, or the daemon is in another mode (no failsafe judges it:
    an old reference against a fresh estimate is no tracking error)."""
    if st.control is None or st.control["mode"] not in TRACKING_MODES or any(
            stale_s(st, ch, now_s) is not None for ch in ("state", "control")):
        return None
    pos = st.state.get("pos") if st.state else None
    ref = st.control.get("ref_pos") if st.control else None
    if not pos or not ref or not all(math.isfinite(v) for v in (*pos, *ref)):
        return None
    return math.dist(pos, ref)


def _noise_from(st: MonitorState, s: dict) -> str:
    """Where V comes from: the cycle's source, with the message the position source sends
    when the newest ``noise_source`` event named it ("vo (VISION_POSITION_ESTIMATE)")."""
    src = s.get("noise_source") or "-"
    rep = st.noise_report
    if src == "vo" and rep is not None and rep[1]:
        return f"vo ({rep[1]})"
    return src


def _header(st: MonitorState, now_s: float, width: int) -> list[str]:
    L = _wrap("repc monitor  ", [f"vehicle {st.vehicle_id}", st.endpoint], width, sep="  ")
    status = daemon_status(st, now_s)
    since = f" for {_age(now_s, st.alive_changed_s)}" if st.alive_changed_s is not None else ""
    L += _row("daemon", [f"{status}{since}", f"t {_f(st.daemon_t_s, '.2f')} s",
                         f"msgs {sum(st.counts.values())}", f"malformed {st.malformed}"], width)
    if status == "LOST":
        L += _wrap("!! ", ["daemon LOST: its liveliness token was dropped (stopped or "
                           "unreachable)"], width)
    return L


def _mode(st: MonitorState, now_s: float, width: int) -> list[str]:
    c = st.control
    if c is None:
        return _row("mode", ["- (no control message yet)"], width)
    parts = [*_stale_flag(st, now_s), c["mode"] or "-", f"status {c['status'] or 'ok'}"]
    if c["lap"] is not None and c["lap"] >= 0:
        parts.append(f"lap {c['lap'] + 1}")
    me = c.get("model_error")        # None while the daemon's monitor warms up
    if me is not None and any(x > 1.25 for x in me):
        parts.append("W TOO SMALL")
    return _row("mode", [*parts, f"model err/W {_v(me, '.2f')}"], width)


def _estimate(st: MonitorState, width: int) -> list[str]:
    s = st.state
    if s is None:
        return [*_row("estimate", ["- (no state message yet)"], width),
                *_row("cov diag", ["-"], width), "", *_row("noise V", ["-"], width)]
    cov = s["cov"]
    age_ms = s["age_s"] * 1e3 if s["age_s"] is not None else None
    sd = [math.sqrt(v) if v >= 0 else math.nan for v in s["noise"]] if s.get("noise") \
        else None
    return [
        *_row("estimate", [f"pos NED {_v(s['pos'])} m", f"vel {_v(s['vel'], '+.2f')} m/s"],
              width),
        *_row("cov diag", [f"pos {_v(cov[:3] if cov else None, '.1e')} m^2",
                           f"vel {_v(cov[3:] if cov else None, '.1e')} m^2/s^2"], width),
        *_row("", [f"source {s['cov_source'] or '-'}", f"VO quality {_quality(s['vo'])}",
                   f"sample age {_f(age_ms, '.1f')} ms"], width),
        *_row("noise V", [f"from {_noise_from(st, s)}",
                          f"sigma pos {_v(sd[:3] if sd else None, '.3f')} m",
                          f"vel {_v(sd[3:] if sd else None, '.3f')} m/s"], width),
    ]


def _tube(st: MonitorState, width: int) -> list[str]:
    tb = st.tube
    if tb is None:
        return [*_row("tube", ["- (no tube message yet)"], width), ""]
    k0, mx = tb["k0"], tb["max"]
    return [*_row("tube k=0", [f"pos {_v(k0[:3], '.3f')} m", f"vel {_v(k0[3:6], '.3f')} m/s",
                               f"alpha {_f(tb['alpha'], '.3g')}"], width),
            *_row("tube max", [f"pos {_v(mx[:3], '.3f')} m", f"vel {_v(mx[3:6], '.3f')} m/s",
                               f"N {tb['horizon'] or '-'}"], width)]


def _control(st: MonitorState, now_s: float, width: int) -> list[str]:
    c = st.control
    if c is None:
        return [*_row("control", ["-"], width), *_row("reference", ["-"], width)]
    flag = _stale_flag(st, now_s)
    idx = "intermediate (-1)" if c["index"] < 0 else str(c["index"])
    return [
        *_row("control", [*flag, "hit" if c["hit"] else "MISS", f"index {idx}",
                          f"thrust {_f(c['thrust'], '.3f')}",
                          f"u NED {_v(c['u'], '+.2f')} m/s^2"], width),
        *_row("reference", [*flag, f"error {_f(_tracking_error(st, now_s), '.3f')} m",
                            f"pos NED {_v(c.get('ref_pos'))} m",
                            f"vel {_v(c.get('ref_vel'), '+.2f')} m/s"], width),
    ]


def _database(st: MonitorState, now_s: float, width: int) -> list[str]:
    db, snap = st.db, st.snapshot
    shown = db or snap        # db is sent on change only: the start-up snapshot until then
    db_txt = (f"size {shown['size']} / {shown['capacity']}  rev {shown['revision']}"
              if shown else "size - (no db message yet)")
    snap_txt = (f"snapshot {snap['size']} entries rev {snap['revision']}" if snap is not None
                else f"snapshot {st.snapshot_error or 'pending'}")
    hr = st.hit_rate()
    q50, q99 = st.times_us("query")
    c50, c99 = st.times_us("cycle")
    ages = [f"{ch} {_age(now_s, st.last_rx_s.get(ch))}"
            f"{'!' if stale_s(st, ch, now_s) is not None else ''}"
            for ch in ("state", "control", "tube", "db", "events")]
    return [
        *_row("database", [db_txt, snap_txt], width),
        *_row("hit rate", [f"{_f(hr * 100 if hr is not None else None, '.1f')} % (last "
                           f"{len(st.cycles)} cycles)",
                           f"hits {st.hits_total}  misses {st.misses_total}"], width),
        *_row("query us", [f"p50 {_f(q50, '.0f')}  p99 {_f(q99, '.0f')}",
                           f"cycle us  p50 {_f(c50, '.0f')}  p99 {_f(c99, '.0f')}"], width,
              sep="     "),
        *_row("last rx", ages, width, sep="  "),
    ]


def _event(e: dict, width: int) -> list[str]:
    fields = [_f(e["t_s"], "8.2f"), f"{e['severity']:8s}", f"{e['kind']:18s}"]
    return _wrap("  ", [*fields, *e["message"].split()], width, sep=" ", indent="    ")


def _events(st: MonitorState, width: int, room: int | None) -> list[str]:
    """The events' header and the newest events whose lines fit in ``room`` (None: all)."""
    n = st.events.maxlen or 6
    blocks = [_event(e, width) for e in list(st.events)[-n:]]
    if not blocks:
        return [f"events (last {n})", "  -"]
    kept, used = [], 1
    for b in reversed(blocks):
        if room is not None and used + len(b) > room:
            break
        kept.insert(0, b)
        used += len(b)
    hidden = len(blocks) - len(kept)
    head = f"events (last {n}" + (f": {hidden} off screen)" if hidden else ")")
    return [head, *(line for b in kept for line in b)]


def render(st: MonitorState, now_s: float, width: int = WIDTH,
           height: int | None = None) -> list[str]:
    """The screen for ``st`` at consumer time ``now_s`` (monotonic s): lines of exactly
    ``width`` columns (at least MIN_WIDTH), at most ``height`` of them (None: no limit),
    the newest events kept when they do not all fit."""
    width = max(MIN_WIDTH, int(width))
    body = [*_header(st, now_s, width), *_mode(st, now_s, width), *_estimate(st, width),
            *_tube(st, width), *_control(st, now_s, width), *_database(st, now_s, width)]
    room = None if height is None else height - len(body)
    lines = body + (_events(st, width, room) if room is None or room >= 2 else [])
    if height is not None:
        lines = lines[:max(1, height)]
    return [_fit(x, width) for x in lines]
