"""Fly a plan: each flight through ``repc_companion.demo.run.fly`` (plant and daemon as two
processes on loopback, lockstep, seeded), J at a time in worker processes, one JSON record per
flight under ``DIR/runs/<scenario>/<variant>/<seed>.json``. A finished record is never redone;
a failed one (status "failed", with the log tail) is retried by the next invocation.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from repc_companion.demo.metrics import mission_laps
from repc_companion.demo.metrics import rounded_list as _rounded
from repc_companion.evaluate.plan import RunSpec

FLIGHT_TIMEOUT_S = 200.0           # wall s; a flight takes 20-90 s here


# ---------------------------------------------------------------- records


def write_record(path: Path, record: dict) -> None:
    """Atomic write (temp file + rename) so an interrupted campaign never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, separators=(",", ":")))
    os.replace(tmp, path)


def read_record(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def load_records(out: Path) -> list[dict]:
    """Every record under ``out/runs`` (finished and failed), sorted by key."""
    recs = [r for p in sorted(Path(out).glob("runs/*/*/*.json")) if (r := read_record(p))]
    return sorted(recs, key=lambda r: (r["scenario"], r["variant"]["name"], r["seed"]))


def is_done(spec: RunSpec, out: Path) -> bool:
    rec = read_record(spec.record_path(out))
    return rec is not None and rec.get("status") == "ok"


def _base(spec: RunSpec) -> dict:
    v = spec.variant
    return {"key": spec.key, "scenario": spec.scenario, "seed": spec.seed,
            "variant": {"name": v.name, "controller": v.controller, "adaptation": v.adaptation,
                        "fixed_scale": v.fixed_scale}}


def failed_record(spec: RunSpec, error: str, wall_s: float = 0.0) -> dict:
    lines = error.strip().splitlines()
    return {**_base(spec), "status": "failed", "error": lines[0] if lines else "",
            "log_tail": lines[-20:], "wall_s": round(wall_s, 2),
            "finished_unix_s": round(time.time(), 1)}


# ---------------------------------------------------------------- one flight


def tube_summary(tube: list[dict]) -> dict:
    """Velocity rows of the logged tube: stage-1 bound over time and the largest bound."""
    if not tube:
        return {"max_delta_x": None, "series": {}}
    dx = np.array([m["delta_x"] for m in tube], dtype=float)       # (T, N+1, n)
    stage = min(1, dx.shape[1] - 1)
    return {"max_delta_x": _rounded(np.nanmax(dx, axis=(0, 1)), 5),
            "series": {"t_s": _rounded([m["t_s"] for m in tube], 3),
                       "dvel_stage1": _rounded(dx[:, stage, 3:6], 5),
                       "dvel_max": _rounded(np.nanmax(dx[:, :, 3:6], axis=1), 5)}}


def execute(spec: RunSpec, out: Path, fixed_delta_x=None,
            timeout_s: float = FLIGHT_TIMEOUT_S) -> dict:
    """Fly one spec (in a worker process), write and return its record; never raises."""
    from repc_companion.demo.metrics import flight_details
    from repc_companion.demo.run import fly
    from repc_companion.telemetry.mcap_log import read_channels

    t0 = time.monotonic()
    sets = spec.overrides()
    if fixed_delta_x is not None:
        fixed_delta_x = pad_bound(spec, fixed_delta_x)
        sets.append("controller.fixed_delta_x=" + json.dumps([float(v) for v in fixed_delta_x]))
    args = argparse.Namespace(scenario=spec.scenario, controller=spec.variant.controller,
                              seed=spec.seed, set=sets, state_dir=None, realtime=False,
                              flavour="px4", timeout=timeout_s, log=None)
    try:
        with tempfile.TemporaryDirectory(prefix="repc-eval-") as tmp:
            work = Path(tmp)
            summary = fly(args, work)
            cfg_vmax = _vmax(work / "daemon.yaml")
            truth = _channel(read_channels(work / "truth.mcap"), "/truth")
            daemon = read_channels(work / "daemon.mcap")
            control = _channel(daemon, "/control")
            tube = tube_summary(_channel(daemon, "/tube"))
            details = flight_details(truth, mission_laps(control), cfg_vmax,
                                     with_series=True)
        series = details.pop("series")
        series["tube"] = tube["series"]
        rec = {**_base(spec), "status": "ok", "overrides": sets, "vel_max_m_s": cfg_vmax,
               "fixed_delta_x": None if fixed_delta_x is None else _rounded(fixed_delta_x, 5),
               "summary": summary, "details": details, "tube_max_delta_x": tube["max_delta_x"],
               "series": series, "wall_s": round(time.monotonic() - t0, 2),
               "finished_unix_s": round(time.time(), 1)}
    except Exception as exc:                      # recorded, retried by the next invocation
        text = str(exc) if isinstance(exc, RuntimeError) else traceback.format_exc()
        rec = failed_record(spec, text, time.monotonic() - t0)
    write_record(spec.record_path(out), rec)
    return rec


def pad_bound(spec: RunSpec, delta_x) -> list[float]:
    """The logged tube carries the six translational states; the controller's model may carry
    more (the attitude-lag model, n = 9: thrust-acceleration states, no state constraints).
    Those get a zero fixed bound."""
    from repc_companion.config import build_settings
    from repc_companion.demo.run import _overrides, demo_config

    cfg = demo_config(spec.scenario, "robust-epc", 0, 0, Path(tempfile.gettempdir()), False,
                      "px4", _overrides(spec.overrides()))
    n = build_settings(cfg).model.n
    return [float(v) for v in delta_x][:n] + [0.0] * max(0, n - len(delta_x))


def _channel(channels: dict, suffix: str) -> list[dict]:
    return next((v for k, v in channels.items() if k.endswith(suffix)), [])


def _vmax(cfg_path: Path) -> list[float]:
    import yaml

    return [float(v) for v in yaml.safe_load(cfg_path.read_text())["constraints"]["vel_max_m_s"]]


# ---------------------------------------------------------------- the campaign


def fixed_bound(spec: RunSpec, specs: list[RunSpec], out: Path):
    """The bound of a fixed-bound spec: its scale times the elementwise largest bound of the
    scenario's finished Robust EPC flights (None when none finished)."""
    bounds = []
    for s in specs:
        if s.scenario == spec.scenario and s.variant.name == spec.depends_on:
            rec = read_record(s.record_path(out))
            if rec and rec.get("status") == "ok" and rec.get("tube_max_delta_x"):
                bounds.append(rec["tube_max_delta_x"])
    if not bounds:
        return None
    return (spec.variant.fixed_scale * np.max(np.array(bounds, dtype=float), axis=0)).tolist()


class Progress:
    """One line per finished flight (rewritten in place on a terminal)."""

    def __init__(self, total: int, skipped: int, jobs: int, stream=sys.stderr):
        self.total, self.done, self.jobs, self.stream = total, skipped, jobs, stream
        self.t0 = time.monotonic()
        self.walls: list[float] = []
        self.tty = stream.isatty()
        if skipped:
            self._emit(f"{skipped} of {total} flights already finished (not redone)", end="\n")

    def finished(self, rec: dict, running: int) -> None:
        self.done += 1
        self.walls.append(rec.get("wall_s", 0.0))
        left = self.total - self.done
        eta = left * float(np.mean(self.walls)) / self.jobs
        el = time.monotonic() - self.t0
        self._emit(f"[{self.done:3d}/{self.total}] {rec['key']:44s} {rec['status']:6s} "
                   f"{rec.get('wall_s', 0):5.0f} s | {running} running | "
                   f"{el / 60:4.1f} min elapsed, ~{eta / 60:.1f} min left",
                   end="" if self.tty and left else "\n")

    def _emit(self, text: str, end: str) -> None:
        prefix = "\r\x1b[2K" if self.tty else ""
        self.stream.write(prefix + text + end)
        self.stream.flush()


def run_plan(specs: list[RunSpec], out: Path, jobs: int, progress: bool = True,
             timeout_s: float = FLIGHT_TIMEOUT_S, execute_fn=execute) -> dict:
    """Fly every spec that has no finished record; returns {"flown", "failed", "wall_s"}.

    ``execute_fn(spec, out, fixed_delta_x, timeout_s) -> record`` runs in a worker process
    (spawned: it must be importable); it writes the record itself.
    """
    out = Path(out)
    settled = {s.key for s in specs if is_done(s, out)}
    pending = [s for s in specs if s.key not in settled]
    prog = Progress(len(specs), len(settled), jobs) if progress else None
    t0 = time.monotonic()
    flown = failed = 0
    if not pending:
        return {"flown": 0, "failed": 0, "wall_s": 0.0}
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as ex:
        running: dict = {}
        try:
            while pending or running:
                for s in list(pending):
                    if len(running) >= jobs:
                        break
                    bound = None
                    if s.depends_on is not None:
                        deps = [d for d in specs if d.scenario == s.scenario
                                and d.variant.name == s.depends_on]
                        if any(d.key not in settled for d in deps):
                            continue
                        bound = fixed_bound(s, specs, out)
                    pending.remove(s)
                    if s.depends_on is not None and bound is None:
                        rec = failed_record(s, f"no finished {s.depends_on} flight in "
                                               f"{s.scenario} to take the fixed bound from")
                        write_record(s.record_path(out), rec)
                        settled.add(s.key)
                        failed += 1
                        if prog:
                            prog.finished(rec, len(running))
                        continue
                    running[ex.submit(execute_fn, s, out, bound, timeout_s)] = s
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    s = running.pop(fut)
                    try:
                        rec = fut.result()
                    except Exception as exc:             # the worker process itself died
                        rec = failed_record(s, f"worker process failed: {exc!r}")
                        write_record(s.record_path(out), rec)
                    settled.add(s.key)
                    flown += 1
                    failed += rec["status"] != "ok"
                    if prog:
                        prog.finished(rec, len(running))
        except BaseException:
            ex.shutdown(wait=True, cancel_futures=True)
            raise
    return {"flown": flown, "failed": failed, "wall_s": round(time.monotonic() - t0, 1)}
