"""The quiet window (service/quiet.py): helper threads start items only inside it, wait for
the next opening when it has closed, and never longer than max_wait_s. Real threads, bounded
times (tens of milliseconds)."""

from __future__ import annotations

import threading
import time

import pytest

from repc_companion.service.quiet import QuietWindow
from repc_companion.telemetry import schema
from repc_companion.telemetry.mcap_log import FlightLog, read_channels


def _waited(q: QuietWindow) -> float:
    t0 = time.monotonic()
    q.wait()
    return time.monotonic() - t0


def test_open_window_lets_helpers_through_at_once():
    q = QuietWindow(max_wait_s=1.0)
    assert _waited(q) < 0.05                        # open from the start
    q.open_until(time.monotonic() + 10.0)
    assert _waited(q) < 0.05 and q.waits == 0


def test_closed_window_waits_for_the_next_opening():
    q = QuietWindow(max_wait_s=2.0)
    q.open_until(time.monotonic() - 0.001)          # the next sample is due: closed
    opener = threading.Timer(0.08, lambda: q.open_until(time.monotonic() + 10.0))
    opener.start()
    try:
        waited = _waited(q)
    finally:
        opener.cancel()
    assert 0.06 <= waited < 1.5, waited
    assert q.waits == 1 and q.timeouts == 0
    assert _waited(q) < 0.05                        # open again


def test_a_stalled_loop_never_starves_the_helpers():
    q = QuietWindow(max_wait_s=0.05)
    q.open_until(time.monotonic() - 0.001)
    waited = [_waited(q) for _ in range(3)]
    assert all(0.04 <= w < 0.5 for w in waited), waited
    assert q.waits == 3 and q.timeouts == 3


def test_no_lost_opening_between_check_and_wait():
    """An opening that lands while a helper is deciding to wait is never missed: over many
    races the helper waits at most max_wait_s only when no opening came."""
    q = QuietWindow(max_wait_s=0.5)
    for _ in range(200):
        q.open_until(time.monotonic() - 1e-6)
        t = threading.Thread(target=lambda: q.open_until(time.monotonic() + 10.0))
        t.start()
        assert _waited(q) < 0.4
        t.join()
    assert q.timeouts == 0


def test_bad_max_wait_is_refused():
    with pytest.raises(ValueError, match="max_wait_s"):
        QuietWindow(max_wait_s=0.0)


def test_flight_log_asks_the_gate_before_every_item(tmp_path):
    calls = []

    class Gate:
        def wait(self):
            calls.append(time.monotonic())

    log = FlightLog(tmp_path / "f.mcap", "v", start=False)
    log.gate = Gate()
    for i in range(20):
        log.write("state", schema.state_message(i * 0.01, pos_ned_m=[0, 0, -1],
                                                vel_ned_m_s=[0, 0, 0], cov_diag=[0.0] * 6,
                                                vo_quality_pct=90))
    log.start()
    assert log.close(timeout_s=5.0)
    assert len(calls) == 20
    assert len(read_channels(tmp_path / "f.mcap")["repc/v/state"]) == 20
