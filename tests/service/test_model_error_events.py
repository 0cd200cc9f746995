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


def test_the_cycle_feeds_the_monitor_only_consecutive_plausible_learning_cycles(tmp_path):
    import numpy as np

    from repc_companion.config import build_settings
    from repc_companion.demo.run import demo_config
    from repc_companion.service.cycle import ControlCycle, CycleOutput

    cyc = ControlCycle(build_settings(demo_config("hover", "robust-epc", 14550, 17447,
                                                  tmp_path, False, "px4", {})))
    mon, n = cyc.model_error, cyc.ctrl.model.n
    x = np.zeros(n)
    look = (x, None, None, None, False)
    cyc._to_learn, cyc._pred_next = ("transition",), x - 1e-3        # a learning cycle
    for _ in range(3):
        cyc._check_model(look, CycleOutput(None, None))
    assert mon._k == 3
    cyc._pred_next = x - 1.0                       # a 1 m jump (> max_abs_residual 0.5)
    cyc._check_model(look, CycleOutput(None, None))
    assert mon._k == 0
    cyc._pred_next = x - 1e-3
    cyc._check_model(look, CycleOutput(None, None))
    assert mon._k == 1
    cyc._to_learn = None                           # not a learning cycle: the window restarts
    cyc._check_model(look, CycleOutput(None, None))
    assert mon._k == 0
    # warm: the ratio reaches the cycle's control payload
    cyc._to_learn = ("transition",)
    out = None
    for _ in range(mon._warm):
        out = CycleOutput(None, None)
        cyc._check_model(look, out)
    assert out.model_error_ratio is not None and len(out.model_error_ratio) == 3
