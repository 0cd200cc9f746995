"""The daemon reports a flight log that loses records (writer behind the disk, queue full) as
``log_dropped`` events, rate-limited, and its closing summary carries the log's counts."""

from __future__ import annotations

import threading

from repc_companion.config import build_settings
from repc_companion.service.app import CompanionApp


def test_dropped_flight_log_records_are_reported(tmp_path, monkeypatch):
    settings = build_settings({"log": {"path": str(tmp_path / "flight.mcap")},
                               "persistence": {"state_dir": str(tmp_path / "state")}})
    app = CompanionApp(settings)
    assert app._open_flight_log() == ""
    events = []
    monkeypatch.setattr(app, "_event", lambda t, kind, msg, sev="info", data=None:
                        events.append((t, kind, msg, sev, data)))
    stall = threading.Event()
    app.flog.gate = type("Stalled", (), {"wait": lambda self: stall.wait(5.0)})()
    try:
        for k in range(app.flog.queue_size + 40):          # the writer waits at the gate
            app.flog.write("events", {"k": k})
        app._report_log(1.0)
        app._report_log(2.0)                               # nothing new: no second event
        assert [e[1] for e in events] == ["log_dropped"]
        _t, _kind, msg, sev, data = events[0]
        assert sev == "warning" and str(tmp_path / "flight.mcap") in msg
        assert data["failures"] == app.flog.dropped >= 39
        summary = app.summary()["flight_log"]
        assert summary["dropped"] == app.flog.dropped and summary["errors"] == 0
    finally:
        stall.set()
        app.flog.close()
        app.worker.close()


def test_the_tube_is_logged_on_the_autopilot_clock_grid():
    """One tube per 0.1 s of sample time, whatever ran before (a fallback cycle, a late
    sample): the same samples in every lockstep flight of a seed."""
    app = CompanionApp(build_settings({}))
    try:
        times = [k / 100 + 0.0004 for k in range(0, 95)]          # + moments since arrival
        times[30:30] = [0.30 + 0.003]                               # a second cycle at 0.30
        logged = [t for t in times if app._tube_log_due(t)]
        assert [round(t, 2) for t in logged] == [k / 10 for k in range(10)]
    finally:
        app.worker.close()
