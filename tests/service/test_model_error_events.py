"""The process-noise events (service/model_error_events.py): a warning when the model error
N steps ahead exceeds what W expects by 25 % on an axis, an info event once it is covered
again, never closer than 5 s, nothing while the monitor warms up."""

from __future__ import annotations

from repc_companion.service.model_error_events import ModelErrorEvents


def test_a_crossing_is_reported_once_with_hysteresis_and_spacing():
    ev = ModelErrorEvents(0.25)
    assert ev.update(None, 0.0) is None
    assert ev.update([0.5, 1.2, 0.9], 1.0) is None               # below 1.25: quiet
    w = ev.update([0.5, 1.3, 1.6], 2.0)
    assert w.kind == "process_noise_exceeded" and w.severity == "warning"
    assert "1.60x" in w.message and "east and down" in w.message and "0.25 s ahead" in w.message
    assert "fit-process-noise" in w.message and w.data == {"ratio": [0.5, 1.3, 1.6]}
    assert ev.update([0.5, 1.3, 2.0], 3.0) is None               # still exceeded: once
    assert ev.update([0.5, 0.9, 0.8], 4.0) is None               # covered, but < 5 s later
    assert ev.update([0.5, 1.1, 0.8], 8.0) is None               # 1.0 < 1.1: not yet clear
    ok = ev.update([0.5, 0.9, 0.8], 8.5)
    assert ok.kind == "process_noise_covered" and ok.severity == "info"
    assert ev.update([0.5, 0.9, 1.3], 9.0) is None               # 5 s spacing again
    assert ev.update([0.5, 0.9, 1.3], 14.0).kind == "process_noise_exceeded"
