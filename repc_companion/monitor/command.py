"""`repc-companion monitor`: a live terminal view of a running daemon over Zenoh.

Peer mode connecting to ``tcp/127.0.0.1:7447`` (the daemon's default listen endpoint,
multicast scouting off) by default; ``--connect tcp/HOST:PORT`` reaches a daemon on another
host in client mode. ANSI redraw at ~5 Hz on a terminal; on a pipe (or with ``--once``)
plain blocks of lines. Exit 1 when no daemon shows up within ``--timeout``.
"""

from __future__ import annotations

import math
import re
import signal
import sys
import threading
import time

from .render import render
from .view import MonitorState, fold

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"   # = telemetry.subscriber.DEFAULT_ENDPOINT
_LOCATOR = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
REFRESH_S = 0.2          # terminal redraw period (~5 Hz)
PLAIN_PERIOD_S = 1.0     # a plain block per second when stdout is not a terminal
SETTLE_S = 3.0           # --once: after the daemon is found, wait this long for a full picture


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
    p.add_argument("--width", default="80", metavar="COLS", help="screen width (columns)")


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
    width = _positive("--width", args.width, integer=True)
    if width < 40:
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


def run(args) -> int:
    from repc_companion.telemetry.subscriber import SubscriberError, TelemetrySubscriber

    o = parse_options(args)
    st = MonitorState(o["vehicle"], endpoint=f"{o['mode']} {o['endpoint']}",
                      started_s=time.monotonic())
    tty = sys.stdout.isatty() and not o["once"]
    stop = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    t0 = time.monotonic()
    sub = TelemetrySubscriber(o["vehicle"], connect=[o["endpoint"]], mode=o["mode"])
    while True:   # client mode: opening fails until the daemon (or a router) is reachable
        try:
            sub.open()
            break
        except SubscriberError as exc:
            if stop.is_set() or time.monotonic() - t0 > o["timeout_s"]:
                signal.signal(signal.SIGTERM, old)
                print(f"repc-companion monitor: no daemon for vehicle {o['vehicle']!r} at "
                      f"{o['endpoint']} within {o['timeout_s']:g} s: {exc}", file=sys.stderr)
                return 1
            stop.wait(0.5)
    out = sys.stdout
    found_at = None
    events_asked = False
    last_plain = -math.inf
    try:
        query = sub.query_snapshot_async(timeout_s=min(2.0, o["timeout_s"]))
        asked_s = time.monotonic()
        if tty:
            out.write("\x1b[?25l")                       # hide the cursor while redrawing
        while not stop.is_set():
            now = time.monotonic()
            for item in sub.drain():
                fold(st, item)
            if st.found and found_at is None:
                found_at = now
            # What happened before we joined (or while the daemon was away): its last events.
            if st.found and st.alive is not False and not events_asked:
                sub.query_events_async(timeout_s=2.0)
                events_asked = True
            elif st.alive is False:
                events_asked = False      # the daemon went away: ask again when it is back
            # The daemon came up after us, or had no snapshot yet: ask again (1 Hz) until
            # there is a snapshot or a db message.
            if (found_at is not None and st.snapshot is None and st.db is None
                    and not query.is_alive() and now - asked_s > 1.0):
                query, asked_s = sub.query_snapshot_async(timeout_s=2.0), now
            if found_at is None and now - t0 > o["timeout_s"]:
                if tty:
                    out.write("\x1b[?25h\n")
                print(f"repc-companion monitor: no daemon for vehicle {o['vehicle']!r} at "
                      f"{o['endpoint']} ({o['mode']} mode) within {o['timeout_s']:g} s "
                      "(is it running? check --vehicle and --connect)", file=sys.stderr)
                return 1
            if o["once"]:
                if found_at is not None and (_complete(st) or now - found_at > SETTLE_S
                                             or now - t0 > o["timeout_s"]):
                    out.write("\n".join(render(st, now, o["width"])) + "\n")
                    out.flush()
                    return 0
            elif tty:
                lines = render(st, now, o["width"])
                out.write("\x1b[H\x1b[2J" + "\r\n".join(lines) + "\r\n")
                out.flush()
            elif now - last_plain >= PLAIN_PERIOD_S and found_at is not None:
                last_plain = now
                out.write("\n".join(render(st, now, o["width"])) + "\n\n")
                out.flush()
            if o["duration_s"] is not None and now - t0 > o["duration_s"]:
                break
            stop.wait(REFRESH_S if (tty or o["once"]) else 0.1)
    except KeyboardInterrupt:
        pass
    finally:
        if tty:
            out.write("\x1b[?25h")
            out.flush()
        sub.close()
        signal.signal(signal.SIGTERM, old)
    return 0
