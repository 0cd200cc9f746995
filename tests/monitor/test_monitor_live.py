"""`repc-companion monitor` as a process against a live telemetry publisher on loopback (the
daemon's own TelemetryPublisher, driven by a test thread), in peer and client mode, in a
pseudo-terminal (ANSI redraw, the daemon LOST when its token goes, the terminal's size), a
daemon restarted under it, with no daemon, and against a port that never speaks Zenoh."""

from __future__ import annotations

import contextlib
import fcntl
import os
import pty
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import termios
import threading
import time

import numpy as np
import pytest

from repc_companion.demo.run import free_port as _free_port
from repc_companion.telemetry import schema
from repc_companion.telemetry.publisher import TelemetryPublisher
from repc_companion.telemetry.settings import TelemetrySettings

VID = "montest"


def free_port() -> int:
    return _free_port(socket.SOCK_STREAM)


@contextlib.contextmanager
def live_daemon(port=None, *, t0=0.0, db_size=17, db_every=25, first_events=None):
    """A publisher like the daemon's: state/control/tube at 50 Hz from daemon time ``t0``, db
    every ``db_every`` cycles (None: once, like a daemon whose table does not change), events,
    the db/snapshot queryable; and malformed payloads (not repc.v1, bad fields) on the keys.
    ``first_events``: (t_s, kind, message) published first (default: one startup event)."""
    port = port or free_port()
    ep = f"tcp/127.0.0.1:{port}"
    pub = TelemetryPublisher(TelemetrySettings(vehicle_id=VID, listen_endpoints=(ep,)))
    assert pub.wait_ready(5.0)
    for t, kind, message in first_events or [(0.0, "startup", "before any monitor")]:
        pub.publish_event(schema.event_message(t, kind=kind, message=message))
    stop = threading.Event()

    def loop():
        k = 0
        while not stop.is_set():
            t = t0 + 0.02 * k
            pub.publish_state(schema.state_message(
                t, pos_ned_m=[0.0, 1.0, -1.0], vel_ned_m_s=[0.0, 0.5, 0.0],
                cov_diag=[1e-4] * 6, vo_quality_pct=90))
            pub.publish_control(schema.control_message(
                t, u_ned_m_s2=[0, 0, -9.8], controller_index=k % 5, hit=True,
                query_us=42.0, cycle_us=777.0, mode="mission"))
            pub.publish_tube(schema.tube_message(
                t, delta_x=np.full((26, 6), 0.05), delta_u=np.zeros((25, 3)), alpha=0.05))
            if k % 250 == 0:
                pub.publish_event(schema.event_message(t, kind="tick", message=f"k {k}"))
            if k == 0 or (db_every and k % db_every == 0):
                entries = [schema.db_entry(i, [0], 1.0, 1, 0.0) for i in range(db_size)]
                msg = schema.db_message(t, revision=k // 25, capacity=300, entries=entries)
                pub.publish_db(msg)
                pub.set_db_snapshot({**msg, "type": "db_snapshot"})
                pub.publish_state({"schema": "repc.v0", "junk": k})          # malformed
                pub.publish_control({"schema": "repc.v1", "type": "control",
                                     "controller_index": "x"})             # malformed
            k += 1
            stop.wait(0.02)

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        yield ep, pub
    finally:
        stop.set()
        th.join(5.0)
        pub.close(timeout_s=3.0)


@contextlib.contextmanager
def silent_listener():
    """A loopback TCP port that accepts connections and never says a word (no Zenoh)."""
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(0.1)
    accepted, stop, conns = threading.Event(), threading.Event(), []

    def serve():
        while not stop.is_set():
            try:
                conns.append(srv.accept()[0])
                accepted.set()
            except OSError:
                pass

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    try:
        yield srv.getsockname()[1], accepted
    finally:
        stop.set()
        th.join(5.0)
        for c in conns:
            c.close()
        srv.close()


def _env():
    """The environment without COLUMNS / LINES (the terminal's own size must rule)."""
    return {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}


def _live_monitor(ep: str, **popen) -> subprocess.Popen:
    """The live monitor (up to 60 s) connected to ``ep`` in peer mode."""
    return subprocess.Popen(
        [sys.executable, "-m", "repc_companion", "monitor", "--vehicle", VID, "--connect", ep,
         "--mode", "peer", "--timeout", "20", "--duration", "60"], env=_env(), **popen)


def monitor(*args, timeout_s=60.0):
    return subprocess.run([sys.executable, "-m", "repc_companion", "monitor", "--vehicle", VID,
                           *args], capture_output=True, text=True, timeout=timeout_s, env=_env())


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_once_prints_the_screen_with_mode_db_size_and_cycle_times(mode):
    with live_daemon() as (ep, _pub):
        time.sleep(0.5)                   # a few garbage samples are out before we subscribe
        r = monitor("--connect", ep, "--mode", mode, "--once", "--timeout", "20")
    assert r.returncode == 0, r.stderr[-2000:]
    print(r.stdout)
    text = r.stdout
    assert "\x1b[" not in text                                   # plain lines, no ANSI
    assert f"{mode} {ep}" in text and "ALIVE" in text
    assert "mode      mission" in text
    assert re.search(r"database  size 17 / 300", text), text
    assert all(len(x) <= 80 for x in text.splitlines())          # a pipe: 80 columns
    assert "cycle us  p50 777  p99 777" in text and "query us  p50 42  p99 42" in text
    assert "hit rate  100.0 %" in text
    assert "tube k=0  pos 0.050 0.050 0.050 m" in text
    # published before the monitor started: only the events/recent answer can show it
    assert re.search(r"0\.00 info +startup +before any monitor", text), text


def _read_pty(fd, proc, until, timeout_s):
    buf = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            if until(buf):
                return buf
        elif proc.poll() is not None:
            break
    return buf


def test_tty_redraws_and_shows_the_daemon_lost():
    master, slave = pty.openpty()
    with live_daemon() as (ep, pub):
        proc = _live_monitor(ep, stdin=slave, stdout=slave, stderr=slave, close_fds=True)
        os.close(slave)
        try:
            seen = _read_pty(master, proc, lambda b: b.count(b"\x1b[H\x1b[2J") >= 8
                             and b"mode      mission" in b, 40.0)
            assert b"\x1b[H\x1b[2J" in seen and b"mode      mission" in seen, seen[-3000:]
            pub.close(timeout_s=3.0)            # the daemon goes away: its token is dropped
            lost = _read_pty(master, proc, lambda b: b"LOST" in b, 20.0)
            assert b"LOST" in lost and b"daemon LOST" in lost, lost[-3000:]
        finally:
            _stop(proc)
            os.close(master)
    last = seen.split(b"\x1b[H\x1b[2J")[-2].decode(errors="replace")    # a whole screen
    assert re.search(r"malformed [1-9]", last), last          # garbage counted, no traceback
    assert "Traceback" not in (seen + lost).decode(errors="replace")


def test_no_daemon_is_a_clear_message_and_exit_1():
    port = free_port()
    r = monitor("--connect", f"tcp/127.0.0.1:{port}", "--mode", "peer", "--once",
                "--timeout", "1")
    assert r.returncode == 1
    assert "no daemon for vehicle 'montest'" in r.stderr and str(port) in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = monitor("--connect", f"tcp/127.0.0.1:{port}", "--once", "--timeout", "1")  # client
    assert r.returncode == 1 and "no daemon" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, needle", [
    (["--timeout", "0"], "--timeout '0'"),
    (["--timeout", "soon"], "--timeout 'soon'"),
    (["--connect", "192.168.1.10"], "--connect '192.168.1.10'"),
    (["--vehicle", "a/b"], "--vehicle 'a/b'"),
    (["--width", "20"], "--width '20'"),
])
def test_bad_options_are_one_line_exit_2(argv, needle, capsys):
    from repc_companion.cli import main

    assert main(["monitor", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err


def _set_size(fd, cols, rows):
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))


def _frames(buf: bytes) -> list[list[str]]:
    """The complete screens of an ANSI redraw (each followed by the next one's clear)."""
    screens = buf.decode(errors="replace").split("\x1b[H\x1b[2J")[1:-1]
    return [x.split("\r\n") for x in screens]


def _stop(proc):
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


def test_tty_screen_fits_a_small_terminal_and_follows_a_resize():
    master, slave = pty.openpty()
    _set_size(slave, 60, 20)
    with live_daemon() as (ep, _pub):
        proc = _live_monitor(ep, stdin=slave, stdout=slave, stderr=slave, close_fds=True)
        os.close(slave)
        try:
            small = _read_pty(master, proc, lambda b: len(_frames(b)) >= 5
                              and b"mode      mission" in b.split(b"\x1b[H")[-2], 40.0)
            _set_size(master, 100, 30)
            big = _read_pty(master, proc, lambda b: sum(
                max(map(len, f)) > 60 for f in _frames(b)) >= 3, 20.0)
        finally:
            _stop(proc)
            os.close(master)
    frames = _frames(small)
    assert len(frames) >= 5 and any("mode      mission" in x for x in frames[-1]), small[-2000:]
    for f in frames:                                  # nothing scrolls off the top
        assert len(f) <= 20 and max(map(len, f)) <= 60, f
    assert frames[-1][0].startswith("repc monitor  vehicle montest")
    wide = [f for f in _frames(big) if max(map(len, f)) > 60]
    assert len(wide) >= 3, big[-2000:]                # re-read on every redraw
    assert all(len(f) <= 30 and max(map(len, f)) <= 100 for f in wide)


def _last_block(buf: bytes) -> str:
    """The last complete plain block (blocks end with an empty line)."""
    parts = buf.decode(errors="replace").split("\n\n")
    return parts[-2] if len(parts) >= 2 else ""


def test_a_restarted_daemon_is_shown_not_the_old_one():
    port = free_port()
    old_events = [(100.0 + 0.01 * i, "old", f"old daemon {i}") for i in range(6)]
    proc = None
    try:
        with live_daemon(port, t0=100.0, db_size=50, db_every=None,
                         first_events=old_events) as (ep, _pub):
            proc = _live_monitor(ep, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            before = _last_block(_read_pty(proc.stdout.fileno(), proc, lambda b: all(
                x in _last_block(b) for x in ("size 50 / 300", "old daemon 5")), 30.0))
        # The daemon restarts: its start-up event is stamped 0.0, its table is not changing
        # (db is sent on change only) and its clock starts again.
        with live_daemon(port, t0=0.0, db_size=1, db_every=None,
                         first_events=[(0.0, "startup", "new daemon up")]):
            after = _last_block(_read_pty(proc.stdout.fileno(), proc, lambda b: all(
                x in _last_block(b) for x in ("ALIVE", "size 1 / 300", "new daemon up")),
                30.0))
    finally:
        if proc is not None:
            _stop(proc)
    assert "size 50 / 300" in before and "old daemon 5" in before, before
    assert "size 1 / 300" in after and "new daemon up" in after, after
    assert "old daemon" not in after
    t = float(re.search(r"daemon    ALIVE.*?   t (\d+\.\d+) s", after).group(1))
    assert t < 50.0, after                         # the new daemon's clock, not the old one's
    hits = int(re.search(r"hits (\d+)", after).group(1))
    assert hits < int(re.search(r"hits (\d+)", before).group(1)) + 50 * 2, (before, after)
    assert "Traceback" not in proc.stderr.read().decode(errors="replace")


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_timeout_holds_against_a_port_that_never_speaks_zenoh(mode):
    with silent_listener() as (port, accepted):
        t0 = time.monotonic()
        r = monitor("--connect", f"tcp/127.0.0.1:{port}", "--mode", mode, "--once",
                    "--timeout", "1", timeout_s=40.0)
        took = time.monotonic() - t0
    assert accepted.is_set()                        # it got as far as the listener
    assert r.returncode == 1 and "no daemon for vehicle 'montest'" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert took < 8.0, took                 # one zenoh.open there blocks ~10 s (open_timeout)


#: The CLI with Python's own Ctrl-C handling even when SIGINT came in ignored (a background
#: job of a non-interactive shell), as it is on a terminal.
_CLI_WITH_SIGINT = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler)"
                    "; from repc_companion.cli import main; sys.exit(main(sys.argv[1:]))")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_while_connecting_is_a_clean_exit_at_once(sig):
    with silent_listener() as (port, accepted):
        proc = subprocess.Popen(
            [sys.executable, "-c", _CLI_WITH_SIGINT, "monitor", "--vehicle", VID, "--connect",
             f"tcp/127.0.0.1:{port}", "--timeout", "30"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
        try:
            assert accepted.wait(30.0)              # the monitor is inside zenoh.open
            time.sleep(0.3)
            t0 = time.monotonic()
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=30)
            took = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                _stop(proc)
    assert proc.returncode == 0 and err == "" and out == "", (proc.returncode, err)
    assert took < 3.0, took
