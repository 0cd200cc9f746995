"""`repc-companion monitor`: a live terminal view of a running daemon over Zenoh.

Peer mode connecting to ``tcp/127.0.0.1:7447`` (the daemon's default listen endpoint,
multicast scouting off) by default; ``--connect tcp/HOST:PORT`` reaches a daemon on another
host in client mode. ANSI redraw at ~5 Hz on a terminal, at the terminal's size (re-read on
every redraw); on a pipe (or with ``--once``) plain blocks of lines. Exit 1 when no daemon
shows up within ``--timeout`` (the session's open included: it runs on a thread of its own,
so neither a Zenoh handshake that never comes nor Ctrl-C waits for it). Ctrl-C or SIGTERM:
exit 0.
"""

from __future__ import annotations

import math
import re
import shutil
import signal
import sys
import threading
import time

from .render import MIN_WIDTH, WIDTH, render
from .view import MonitorState, fold

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"   # = telemetry.subscriber.DEFAULT_ENDPOINT
_LOCATOR = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
REFRESH_S = 0.2          # terminal redraw period (~5 Hz)
PLAIN_PERIOD_S = 1.0     # a plain block per second when stdout is not a terminal
SETTLE_S = 3.0           # --once: after the daemon is found, wait this long for a full picture
RETRY_S = 0.5            # a session that failed to open is tried again after this
CLOSE_S = 1.0            # the wait for the session's close at exit


def add_arguments(p) -> None:
    p.add_argument("--vehicle", default="vehicle1", help="vehicle id (repc/<id>/...)")
    p.add_argument("--connect", default=None, metavar="ENDPOINT",
                   help="Zenoh locator of the daemon, e.g. tcp/192.168.1.10:7447 (client "
                        "mode); default: peer mode on tcp/127.0.0.1:7447")
    p.add_argument("--mode", default=None, choices=("peer", "client"),
                   help="Zenoh mode (default: client with --connect, peer otherwise)")
    p.add_argument("--once", action="store_true",
                   help="print one screen as plain lines once the daemon is seen, then exit")
    p.add_argument("--timeout", default="10", metavar="S",
                   help="seconds to wait for the daemon before giving up (exit 1)")
    p.add_argument("--duration", default=None, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--width", default=None, metavar="COLS",
                   help="screen width (columns; default: the terminal's, followed when it is "
                        "resized; 80 on a pipe)")


def _positive(name: str, text, *, integer: bool = False):
    from repc_companion.cli import UserError

    try:
        v = int(text) if integer else float(text)
    except (TypeError, ValueError):
        v = None
    if v is None or not math.isfinite(v) or v <= 0:
        kind = "a positive integer" if integer else "a positive number of seconds"
        raise UserError(f"{name} {text!r}: expected {kind}")
    return v


def parse_options(args) -> dict:
    """Validated options; UserError (one line naming the option and value) otherwise."""
    from repc_companion.cli import UserError
    from repc_companion.telemetry.keys import vehicle_keys

    try:
        vehicle_keys(args.vehicle)
    except ValueError:
        raise UserError(f"--vehicle {args.vehicle!r}: expected letters, digits, '_', '.', "
                        "'-'") from None
    if args.connect is not None and not _LOCATOR.match(args.connect):
        raise UserError(f"--connect {args.connect!r}: expected a Zenoh locator such as "
                        "tcp/192.168.1.10:7447")
    width = None if args.width is None else _positive("--width", args.width, integer=True)
    if width is not None and width < 40:
        raise UserError(f"--width {args.width!r}: expected at least 40 columns")
    return {
        "vehicle": args.vehicle,
        "endpoint": args.connect or DEFAULT_ENDPOINT,
        "mode": args.mode or ("client" if args.connect else "peer"),
        "timeout_s": _positive("--timeout", args.timeout),
        "duration_s": None if args.duration is None else _positive("--duration",
                                                                   args.duration),
        "width": width,
        "once": bool(args.once),
    }


def _complete(st: MonitorState) -> bool:
    return st.state is not None and st.control is not None and (
        st.snapshot is not None or st.db is not None) and st.recent_rx_s is not None


def screen_size(width: int | None, tty: bool, terminal=shutil.get_terminal_size
                ) -> tuple[int, int | None]:
    """(width, height) of the next screen: ``--width`` or the terminal's columns (80 on a
    pipe), and on a terminal its lines (a taller screen would scroll off the top); asked
    again for every screen, so a resized terminal is followed."""
    cols, lines = terminal((WIDTH, 24))
    return (width or max(MIN_WIDTH, cols)), (max(1, lines) if tty else None)


class _Opening:
    """``sub.open()`` on a daemon thread, so that waiting for it is bounded (one zenoh.open
    against an endpoint that accepts but never answers blocks ~10 s) and Ctrl-C is seen at
    once. A session that opens after the wait was given up is closed by the thread."""

    def __init__(self, sub):
        self._sub, self._lock, self._given_up = sub, threading.Lock(), False
        self.done = threading.Event()
        self.error: str | None = None
        threading.Thread(target=self._run, name="repc-monitor-open", daemon=True).start()

    def _run(self) -> None:
        try:
            self._sub.open()
        except Exception as exc:          # SubscriberError: one line saying why
            self.error = str(exc) or type(exc).__name__
        with self._lock:
            self.done.set()
            if self._given_up and self.error is None:
                self._sub.close()

    def give_up(self) -> None:
        """Stop waiting (nothing when it is done: the caller owns an open session)."""
        with self._lock:
            self._given_up = not self.done.is_set()


def _close(sub, wait_s: float = CLOSE_S) -> None:
    """``sub.close()``, waited for at most ``wait_s``: a session still in a handshake with an
    endpoint that never answers takes ~10 s to close (peer mode's background connect)."""
    closing = threading.Thread(target=sub.close, name="repc-monitor-close", daemon=True)
    closing.start()
    closing.join(wait_s)


def open_session(sub, deadline: float, stop: threading.Event) -> str | None:
    """Open ``sub`` before ``deadline`` (monotonic s), again every RETRY_S while it fails
    (client mode: until the daemon or a router is reachable). None once it is open; "" when
    ``stop`` was set; otherwise why not (one line)."""
    why = "the Zenoh session did not open in time (the endpoint does not answer Zenoh?)"
    while True:
        opening = _Opening(sub)
        try:
            while not opening.done.wait(0.05):
                if stop.is_set() or time.monotonic() >= deadline:
                    return "" if stop.is_set() else why
        finally:
            opening.give_up()
        if opening.error is None:
            return None
        why = opening.error
        if stop.wait(max(0.0, min(RETRY_S, deadline - time.monotonic()))):
            return ""
        if time.monotonic() >= deadline:
            return why


class _Queries:
    """``db/snapshot`` and ``events/recent``, asked once per daemon run (``st.restarts``
    counts the runs after the first), and the snapshot again at 1 Hz while there is neither
    a snapshot nor a db message (the daemon came up after us, or had no snapshot yet)."""

    def __init__(self, sub, timeout_s: float, now: float):
        self._sub = sub
        self._snapshot = sub.query_snapshot_async(timeout_s=min(2.0, timeout_s))
        self._snapshot_s, self._snapshot_run = now, 0
        self._events_run: int | None = None

    def update(self, st: MonitorState, now: float) -> None:
        if not st.found or st.alive is False:
            return
        if self._events_run != st.restarts:    # what this run said before we heard it
            self._sub.query_events_async(timeout_s=2.0)
            self._events_run = st.restarts
        missing = st.snapshot is None and st.db is None and now - self._snapshot_s > 1.0
        if (missing or self._snapshot_run != st.restarts) and not self._snapshot.is_alive():
            self._snapshot = self._sub.query_snapshot_async(timeout_s=2.0)
            self._snapshot_s, self._snapshot_run = now, st.restarts


def _no_daemon(o: dict, why: str) -> int:
    print(f"repc-companion monitor: no daemon for vehicle {o['vehicle']!r} at {o['endpoint']} "
          f"({o['mode']} mode) within {o['timeout_s']:g} s: {why}", file=sys.stderr)
    return 1


def _watch(sub, st: MonitorState, o: dict, stop: threading.Event, t0: float,
           tty: bool) -> str | None:
    """Fold, ask and draw until ``--duration``, ``stop`` or (``--once``) one screen: None;
    why not when no daemon showed up within ``--timeout``."""
    out = sys.stdout
    queries = _Queries(sub, o["timeout_s"], time.monotonic())
    found_at, last_plain = None, -math.inf
    while not stop.is_set():
        now = time.monotonic()
        for item in sub.drain():
            fold(st, item)
        if st.found and found_at is None:
            found_at = now
        queries.update(st, now)
        if found_at is None and now - t0 > o["timeout_s"]:
            return "is it running? check --vehicle and --connect"
        width, height = screen_size(o["width"], tty)
        if o["once"]:
            if found_at is not None and (_complete(st) or now - found_at > SETTLE_S
                                         or now - t0 > o["timeout_s"]):
                out.write("\n".join(render(st, now, width)) + "\n")
                out.flush()
                return None
        elif tty:        # no newline after the last line: a full screen must not scroll
            lines = (x.rstrip() for x in render(st, now, width, height))
            out.write("\x1b[H\x1b[2J" + "\r\n".join(lines))
            out.flush()
        elif now - last_plain >= PLAIN_PERIOD_S and found_at is not None:
            last_plain = now
            out.write("\n".join(render(st, now, width)) + "\n\n")
            out.flush()
        if o["duration_s"] is not None and now - t0 > o["duration_s"]:
            break
        stop.wait(REFRESH_S if (tty or o["once"]) else 0.1)
    return None


def native_threads_left() -> bool:
    """A session's open or close the monitor stopped waiting for is still inside zenoh: the
    CLI then leaves without interpreter finalization (which aborts the process with it)."""
    return any(t.is_alive() and t.name in ("repc-monitor-open", "repc-monitor-close")
               for t in threading.enumerate())


def run(args) -> int:
    from repc_companion.telemetry.subscriber import TelemetrySubscriber

    o = parse_options(args)
    st = MonitorState(o["vehicle"], endpoint=f"{o['mode']} {o['endpoint']}",
                      started_s=time.monotonic())
    tty = sys.stdout.isatty() and not o["once"]
    stop = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    t0 = time.monotonic()
    sub = TelemetrySubscriber(o["vehicle"], connect=[o["endpoint"]], mode=o["mode"])
    opened = False
    try:            # why: None (done), "" (Ctrl-C, SIGTERM), else why no daemon was found
        why = open_session(sub, t0 + o["timeout_s"], stop)
        if why is None:
            opened = True
            if tty:
                sys.stdout.write("\x1b[?25l")            # hide the cursor while redrawing
            why = _watch(sub, st, o, stop, t0, tty)
    except KeyboardInterrupt:
        why = ""
    finally:
        if opened:
            if tty:
                sys.stdout.write("\x1b[?25h\r\n")
                sys.stdout.flush()
            _close(sub)
        signal.signal(signal.SIGTERM, old)
    return _no_daemon(o, why) if why else 0
