"""The monitor's screen (pure): :func:`render` turns a :class:`MonitorState` into text lines of
a fixed width (no curses); the command redraws them with ANSI codes on a terminal."""

from __future__ import annotations

import math

from .view import MonitorState

WIDTH = 80
#: A channel not heard from for longer than this (s) is shown as stale.
STALE_S = {"state": 0.5, "control": 0.5, "tube": 1.0}


def _f(x, spec: str = "+.3f", none: str = "-") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return format(x, spec)


def _v(xs, spec: str = "+.3f", n: int = 3) -> str:
    if xs is None:
        return " ".join(["-"] * n)
    return " ".join(_f(x, spec) for x in xs[:n])


def _age(now: float, t: float | None) -> str:
    if t is None:
        return "never"
    a = max(0.0, now - t)
    return f"{a * 1e3:.0f} ms" if a < 1.0 else f"{a:.1f} s"


def _fit(line: str, width: int) -> str:
    return line[:width].ljust(width)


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


def _tracking_error(st: MonitorState) -> float | None:
    """Distance (m) of the estimate from the reference position (the supervisor's tracking
    failsafe compares it with supervisor.tracking_error_max_m); None when either is unknown."""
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


def render(st: MonitorState, now_s: float, width: int = WIDTH) -> list[str]:
    """The screen for ``st`` at consumer time ``now_s`` (monotonic s): lines of ``width``."""
    L: list[str] = []
    status = daemon_status(st, now_s)
    since = f" for {_age(now_s, st.alive_changed_s)}" if st.alive_changed_s is not None else ""
    L.append(f"repc monitor  vehicle {st.vehicle_id}  {st.endpoint}")
    total = sum(st.counts.values())
    L.append(f"daemon    {status}{since}   t {_f(st.daemon_t_s, '.2f')} s   msgs {total}"
             f"   malformed {st.malformed}")
    c = st.control
    if c is not None:
        lap = "" if c["lap"] is None or c["lap"] < 0 else f"   lap {c['lap'] + 1}"
        me = c.get("model_error")        # None while the daemon's monitor warms up
        flag = "  W TOO SMALL" if me is not None and max(me) > 1.25 else ""
        L.append(f"mode      {c['mode'] or '-'}   status {c['status'] or 'ok'}{lap}   "
                 f"model err/W {_v(me, '.2f')}{flag}")
    else:
        L.append("mode      - (no control message yet)")
    s = st.state
    if s is not None:
        L.append(f"estimate  pos NED {_v(s['pos'])} m   vel {_v(s['vel'], '+.2f')} m/s")
        cov = s["cov"]
        L.append(f"cov diag  pos {_v(cov[:3] if cov else None, '.1e')} m^2   vel "
                 f"{_v(cov[3:] if cov else None, '.1e')} m^2/s^2")
        vo = _quality(s["vo"])
        L.append(f"          source {s['cov_source'] or '-'}   VO quality {vo}   sample age "
                 f"{_f(s['age_s'] * 1e3 if s['age_s'] is not None else None, '.1f')} ms")
        sd = [math.sqrt(v) if v >= 0 else math.nan for v in s["noise"]] if s.get("noise") \
            else None
        L.append(f"noise V   sigma pos {_v(sd[:3] if sd else None, '.3f')} m   vel "
                 f"{_v(sd[3:] if sd else None, '.3f')} m/s   from {_noise_from(st, s)}")
    else:
        L += ["estimate  - (no state message yet)", "cov diag  -", "", "noise V   -"]
    tb = st.tube
    if tb is not None:
        k0, mx = tb["k0"], tb["max"]
        L.append(f"tube k=0  pos {_v(k0[:3], '.3f')} m   vel {_v(k0[3:6], '.3f')} m/s   "
                 f"alpha {_f(tb['alpha'], '.3g')}")
        L.append(f"tube max  pos {_v(mx[:3], '.3f')} m   vel {_v(mx[3:6], '.3f')} m/s   "
                 f"N {tb['horizon'] or '-'}")
    else:
        L += ["tube      - (no tube message yet)", ""]
    if c is not None:
        idx = "intermediate (-1)" if c["index"] < 0 else str(c["index"])
        L.append(f"control   index {idx}   {'hit' if c['hit'] else 'MISS'}   u NED "
                 f"{_v(c['u'], '+.2f')} m/s^2   thrust {_f(c['thrust'], '.3f')}")
        L.append(f"reference pos NED {_v(c.get('ref_pos'))} m   vel "
                 f"{_v(c.get('ref_vel'), '+.2f')} m/s   error {_f(_tracking_error(st), '.3f')} m")
    else:
        L += ["control   -", "reference -"]
    db, snap = st.db, st.snapshot
    shown = db or snap        # db is sent on change only: the start-up snapshot until then
    db_txt = (f"size {shown['size']} / {shown['capacity']}  rev {shown['revision']}"
              if shown else "size - (no db message yet)")
    if snap is not None:
        snap_txt = f"snapshot {snap['size']} entries rev {snap['revision']}"
    else:
        snap_txt = f"snapshot {st.snapshot_error or 'pending'}"
    L.append(f"database  {db_txt}   {snap_txt}")
    hr = st.hit_rate()
    L.append(f"hit rate  {_f(hr * 100 if hr is not None else None, '.1f')} % (last "
             f"{len(st.cycles)} cycles)   hits {st.hits_total}  misses {st.misses_total}")
    q50, q99 = st.times_us("query")
    c50, c99 = st.times_us("cycle")
    L.append(f"query us  p50 {_f(q50, '.0f')}  p99 {_f(q99, '.0f')}     cycle us  p50 "
             f"{_f(c50, '.0f')}  p99 {_f(c99, '.0f')}")
    ages = []
    for ch in ("state", "control", "tube", "db", "events"):
        t = st.last_rx_s.get(ch)
        stale = t is not None and ch in STALE_S and now_s - t > STALE_S[ch]
        ages.append(f"{ch} {_age(now_s, t)}{'!' if stale else ''}")
    L.append("last rx   " + "  ".join(ages))
    L.append(f"events (last {st.events.maxlen})")
    evs = list(st.events)[-(st.events.maxlen or 6):]
    for e in evs:
        L.append(f"  {_f(e['t_s'], '8.2f')} {e['severity'][:8]:8s} {e['kind'][:18]:18s} "
                 f"{e['message']}")
    L += ["  -"] * (1 if not evs else 0)
    if status == "LOST":
        L.append("!! daemon LOST: its liveliness token was dropped (stopped or unreachable)")
    return [_fit(x, width) for x in L]
