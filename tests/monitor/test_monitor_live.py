"""`repc-companion monitor` as a process against a live telemetry publisher on loopback (the
daemon's own TelemetryPublisher, driven by a test thread), in peer and client mode, in a
pseudo-terminal (ANSI redraw, the daemon LOST when its token goes), and with no daemon."""

from __future__ import annotations

import contextlib
import os
import pty
import re
import select
import socket
import subprocess
import sys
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
def live_daemon():
    """A publisher like the daemon's: state/control/tube at 50 Hz, db on change, events,
    the db/snapshot queryable; and malformed payloads (not repc.v1, bad fields) on the keys."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    pub = TelemetryPublisher(TelemetrySettings(vehicle_id=VID, listen_endpoints=(ep,)))
    assert pub.wait_ready(5.0)
    pub.publish_event(schema.event_message(0.0, kind="startup", message="before any monitor"))
    stop = threading.Event()

    def loop():
        k = 0
        while not stop.is_set():
            t = 0.02 * k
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
            if k % 25 == 0:
                entries = [schema.db_entry(i, [0], 1.0, 1, 0.0) for i in range(17)]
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


def monitor(*args, timeout_s=60.0):
    return subprocess.run([sys.executable, "-m", "repc_companion", "monitor", "--vehicle", VID,
                           *args], capture_output=True, text=True, timeout=timeout_s)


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
        proc = subprocess.Popen(
            [sys.executable, "-m", "repc_companion", "monitor", "--vehicle", VID,
             "--connect", ep, "--mode", "peer", "--timeout", "20", "--duration", "60"],
            stdin=slave, stdout=slave, stderr=slave, close_fds=True)
        os.close(slave)
        try:
            seen = _read_pty(master, proc, lambda b: b.count(b"\x1b[H\x1b[2J") >= 8
                             and b"mode      mission" in b, 40.0)
            assert b"\x1b[H\x1b[2J" in seen and b"mode      mission" in seen, seen[-3000:]
            pub.close(timeout_s=3.0)            # the daemon goes away: its token is dropped
            lost = _read_pty(master, proc, lambda b: b"LOST" in b, 20.0)
            assert b"LOST" in lost and b"daemon LOST" in lost, lost[-3000:]
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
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
