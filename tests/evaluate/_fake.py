"""A stand-in for one flight (importable by the runner's spawned workers): a record from the
spec alone, made by the runner's own record functions (``flight_record`` decides "ok" or
"incomplete" from the stand-in daemon summary, ``measured`` computes the pooled keys from a
synthetic 3-lap flight), so that everything downstream (aggregate, claims, RESULTS.md) reads
what a real flight gives.

What a flight does is arranged per key (``arrange(out, "fail", key)``; once unless
``always``): "fail" (the daemon exits 1), "incomplete" (the daemon ends in the middle of the
mission, as on a signal), "no_control" (completed, but an empty control log: no laps, no
timings), "die" (the worker starts a child, a stand-in daemon, then is killed: SIGKILL),
"hang" (the worker starts a child, then waits in a temporary directory under ``<out>/tmp``
until it is stopped). A worker starting a child
appends "<worker pid> <child pid>" to ``<out>/pids.txt``. Every call appends its key to
``<out>/calls.txt``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from repc_companion.demo.metrics import flight_metrics
from repc_companion.evaluate.runner import (
    failed_record,
    flight_record,
    measured,
    write_record,
)

VMAX = [2.0, 2.0, 1.0]
COMPLETE = "mission_complete: landed and disarmed: mission complete, stopped commanding"


def _flag(out: Path, what: str, key: str) -> Path:
    return out / "fake" / what / key.replace("/", "~")


def arrange(out, what: str, *keys: str, always: bool = False) -> None:
    for key in keys:
        p = _flag(Path(out), what, key)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("always" if always else "once")


def _takes(out: Path, what: str, key: str) -> bool:
    p = _flag(out, what, key)
    try:
        mode = p.read_text()
    except FileNotFoundError:
        return False
    if mode != "always":
        p.unlink()
    return True


def flight(seed: int, violating: int = 0, laps: int = 3, lap_s: float = 2.0):
    """Truth and control of a synthetic back-and-forth flight at 100 Hz (``violating``
    samples of lap 2 at 2.3 m/s east, above VMAX), and its tube."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, laps * lap_s, 0.01)
    lap = (t // lap_s).astype(int)
    y = 1.2 * np.sin(np.pi * t / lap_s)
    vy = 1.2 * np.pi / lap_s * np.cos(np.pi * t / lap_s)
    vy[int(lap_s * 100):int(lap_s * 100) + violating] = 2.3
    truth = [{"t_s": float(ti), "pos_ned_m": [0.02 * rng.standard_normal(), yi, -1.0],
              "vel_ned_m_s": [0.0, v, 0.0]} for ti, yi, v in zip(t, y, vy)]
    control = [{"t_s": float(ti), "setpoint_pos_ned_m": [0.0, yi, -1.0], "lap": int(k),
                "mode": "mission", "status": "ok", "controller_index": int(k), "hit": True,
                "query_us": 50.0 + seed, "cycle_us": 900.0}
               for ti, yi, k in zip(t, y, lap)]
    bound = [0.01, 0.01, 0.01, 0.1 + 0.01 * seed, 0.1, 0.1]
    tube = [{"t_s": float(ti), "delta_x": [bound] * 3} for ti in t[::50]]
    return truth, control, tube


def _child(out: Path) -> None:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    with open(out / "pids.txt", "a") as f:
        f.write(f"{os.getpid()} {child.pid}\n")


def fake_execute(job):
    out, spec = Path(job.out), job.spec
    with open(out / "calls.txt", "a") as f:
        f.write(spec.key + "\n")
    if _takes(out, "die", spec.key):
        _child(out)
        os.kill(os.getpid(), signal.SIGKILL)
    if _takes(out, "hang", spec.key):
        _child(out)
        (out / "tmp").mkdir(exist_ok=True)
        with tempfile.TemporaryDirectory(dir=out / "tmp"):      # removed when it is stopped
            time.sleep(600)
    if _takes(out, "fail", spec.key):
        rec = failed_record(job, "the daemon did not finish cleanly (exit 1); its log:\nboom")
    else:
        # a fixed ordering for the acceptance check: only Robust EPC keeps the constraints
        truth, control, tube = flight(spec.seed, 0 if "robust" in spec.variant.controller
                                      else 10)
        if _takes(out, "no_control", spec.key):
            control = []
        summary = {**flight_metrics(truth, control, VMAX), "db_size": 5, "hits": len(control),
                   "misses": 0, "final_state": "done", "stop_reason": COMPLETE}
        if _takes(out, "incomplete", spec.key):
            summary.update(final_state="mission", stop_reason="")
        fixed = None if job.fixed is None else job.fixed["delta_x"]
        rec = flight_record(job, summary, lambda: measured(truth, control, tube, VMAX, fixed),
                            0.01)
    write_record(spec.record_path(out), rec)
    return json.loads(json.dumps(rec))
