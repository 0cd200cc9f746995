"""Storage failures reach the operator as events (service/storage_events.py), and the
background writers count them without dying."""

from __future__ import annotations

import shutil
import time

from repc_companion.service.storage_events import FailureReports
from repc_companion.telemetry.mcap_log import FlightLog

from ._fake_px4 import airborne


def test_first_failure_then_at_most_one_report_per_interval_then_recovery():
    r = FailureReports("log_error", "flight log /x.mcap", min_interval_s=10.0)
    assert r.update(0.0, 0, "") is None
    ev = r.update(1.0, 1, "write: OSError(28, 'No space left on device')")
    assert ev.kind == "log_error" and ev.severity == "warning"
    assert ev.message == "flight log /x.mcap: write: OSError(28, 'No space left on device')"
    assert ev.data == {"failures": 1, "new": 1,
                       "error": "write: OSError(28, 'No space left on device')"}
    # failing on every cycle for 25 s: two more reports, each counting what came since
    got = [r.update(1.0 + 0.01 * k, 1 + k, "e") for k in range(1, 2500)]
    events = [e for e in got if e is not None]
    assert [e.data["new"] for e in events] == [1000, 1000]
    assert all(e.message.endswith("more failures since the last report)") for e in events)
    # it stops failing: one "recovered" event after the interval, then silence
    last = 2500
    quiet = [r.update(26.0 + 0.5 * k, last, "e") for k in range(40)]
    rec = [e for e in quiet if e is not None]
    assert len(rec) == 2                         # the last failures, then the recovery
    assert rec[0].data["new"] == 499 and rec[1].data.get("recovered") is True
    assert rec[1].severity == "info" and "no failure for 10 s" in rec[1].message
    # a new episode is reported at once again
    ev = r.update(60.0, last + 1, "again")
    assert ev is not None and ev.data["new"] == 1 and "more failures" not in ev.message


def test_a_full_disk_is_counted_by_the_flight_log_which_keeps_running(tmp_path):
    log = FlightLog("/dev/full", "v", flush_period_s=0.05, fsync_period_s=3600.0)
    try:
        for k in range(200):
            log.write("events", {"t_s": k * 0.01, "kind": "x"})
            time.sleep(0.002)
        deadline = time.monotonic() + 5.0
        while log.errors < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert log.errors >= 2 and "No space left on device" in log.last_error
        assert log._thread.is_alive()
        assert log.write("events", {"t_s": 9.0, "kind": "still accepted"})
    finally:
        assert log.close(timeout_s=5.0)


def test_database_saves_failing_in_flight_are_reported(tmp_path):
    state = tmp_path / "state"
    with airborne(tmp_path, {"persistence": {"save_period_s": 0.3}}, settle_s=0.0) as (_ap, d):
        shutil.rmtree(state)
        state.write_text("a file where the state directory was")   # every save fails now
        time.sleep(1.5)
        assert d.alive(), d.output()[-2000:]
    assert d.proc.returncode == 0, d.output()[-2000:]
    ev = [e for e in d.events() if e["kind"] == "database_save_failed"]
    assert ev and ev[0]["severity"] == "warning" and str(state) in ev[0]["message"]
    assert ev[-1]["severity"] == "error" and "could not save the" in ev[-1]["message"]
    assert not any(e["kind"] == "shutdown" and "saved" in e["message"] for e in d.events())
