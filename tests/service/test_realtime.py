"""Issue 5 measurement: a 60 s ``--realtime`` flight (plant and daemon on the wall clock).

    .venv/bin/pytest -m slow tests/service/test_realtime.py -s

Prints deadline misses (lateness > loop.deadline_miss_ms = 5 ms), lateness, the cycle time
(compute: cycle start -> setpoint sent), state-in -> setpoint-out latency and the daemon's CPU
share. Acceptance figures (0 misses, p99 <= 1 ms) are reported, not asserted: on a loaded 2-core
VM they measure the neighbours. What is asserted is robust: the flight completes at ~100 Hz.

``deadline``: the flight configuration (configs/companion_px4.yaml). The state arrives at
100 Hz with a phase unrelated to the deadlines, so state-in -> setpoint-out includes up to one
period of waiting. ``state``: the cycle runs when ODOMETRY arrives (the latency the acceptance
names).
"""

from __future__ import annotations

import argparse
import json

import pytest

from repc_companion.demo.run import fly

LAPS_60S = 10          # linear_noise: ~5.4 s per lap + take-off ~6 s -> ~60 s controlled


@pytest.mark.slow
@pytest.mark.parametrize("trigger", ["deadline", "state"])
def test_realtime_60s_flight_timing(tmp_path, trigger):
    args = argparse.Namespace(scenario="linear_noise", controller="robust-epc", seed=0,
                              log=None, state_dir=None, realtime=True, flavour="px4",
                              timeout=200.0, json=True,
                              set=[f"mission.laps={LAPS_60S}", f"loop.trigger={trigger}"])
    s = fly(args, tmp_path)
    d = json.loads((tmp_path / "daemon_summary.json").read_text())
    share = d["cpu_s"] / s["wall_s"]
    print(f"\nrealtime 60 s, loop.trigger={trigger}: controlled {s['controlled_s']} s, "
          f"wall {s['wall_s']} s, violations {s['violations']} (max {s['max_violation']})"
          f"\n  deadline misses (> 5 ms late): {d['deadline_misses']}"
          f"  lateness ms {d['lateness_ms']}"
          f"\n  cycle_us (compute) {d['cycle_us']}"
          f"\n  state_to_setpoint_us {d.get('state_to_setpoint_us')}"
          f"\n  parts (read / compute / send) {d.get('state_to_setpoint_parts_us')}"
          f"\n  arrival_to_setpoint_us (from the kernel's receive timestamp) "
          f"{d.get('arrival_to_setpoint_us')}\n  arrival -> wake-up {d.get('arrival_wake_us')}"
          f"\n  compiled hits {d.get('compiled_hits')} of {d['hits']} hits, {d['misses']} misses"
          f"\n  gc {d.get('gc')}"
          f"\n  query_us {d['query_us']}"
          f"\n  daemon CPU {d['cpu_s']:.1f} s = {100 * share:.0f} % of one core")
    assert s["final_state"] == "done"
    assert s["controlled_s"] >= 55.0
    assert d["cycle_us"]["count"] >= 0.9 * 100 * s["controlled_s"]
    assert s["violations"] <= 1 and s["max_violation"] <= 0.1
