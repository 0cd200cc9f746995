"""Fly a plan: each flight through ``repc_companion.demo.run.fly`` (plant and daemon as two
processes on loopback, lockstep, seeded), J at a time in worker processes, one JSON record per
flight under ``DIR/runs/<scenario>/<variant>/<seed>.json``.

A record's status: "ok" (the mission flown to its end: pooled), "incomplete" (the daemon
stopped before: final state and stop reason kept, never pooled) or "failed" (with the log
tail). Only an "ok" record flown with the spec's settings (``overrides``), and with the same
code (``code``, see provenance.py) when the caller asks, counts as done: anything else is
flown again by the next invocation. A fixed-bound flight is done only while its bound is still
the one its Robust EPC flights give (``fixed_bound``: the bound and the flights it came from);
it is flown only once every one of them is "ok".

The flights run in ``workers.Workers`` (a session per worker: a terminal's Ctrl-C reaches
only the main process, which stops them all); a worker that dies takes its flight's
processes with it (its session is stopped and the pool rebuilt).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from repc_companion.demo.metrics import mission_laps
from repc_companion.demo.metrics import rounded_list as _rounded
from repc_companion.demo.run import flight_completed as mission_completed
from repc_companion.evaluate.files import read_json, write_json
from repc_companion.evaluate.plan import RunSpec
from repc_companion.evaluate.workers import STOP_GRACE_S, Workers

WAKE_S = 0.25                      # the main thread's longest sleep (signals run then)
FLIGHT_TIMEOUT_S = 200.0           # wall s; a flight takes 20-90 s here


@dataclass(frozen=True)
class Job:
    """One flight for a worker: the spec, the campaign directory, the fixed bound
    ({"delta_x": [...], "from": [Robust EPC keys]}, fixed-bound specs only), the timeout, the
    code identity its record carries and the daemon settings it is flown with (the spec's,
    taken where the plan was built)."""

    spec: RunSpec
    out: str
    fixed: dict | None = None
    timeout_s: float = FLIGHT_TIMEOUT_S
    code: dict | None = None
    overrides: tuple[str, ...] = ()

    @classmethod
    def of(cls, spec: RunSpec, out, fixed=None, timeout_s=FLIGHT_TIMEOUT_S, code=None) -> Job:
        return cls(spec, str(out), fixed, timeout_s, code, tuple(spec.overrides()))


# ---------------------------------------------------------------- records


def write_record(path: Path, record: dict) -> None:
    """Atomic write (temp file + rename) so an interrupted campaign never leaves half a file."""
    write_json(path, record)


def read_record(path: Path) -> dict | None:
    rec = read_json(path)
    return rec if isinstance(rec, dict) else None


def load_records(out: Path) -> list[dict]:
    """Every record under ``out/runs`` (any status, as :func:`record_status` has it), sorted
    by key."""
    recs = [r for p in sorted(Path(out).glob("runs/*/*/*.json")) if (r := read_record(p))]
    for r in recs:
        r["status"] = record_status(r)
    return sorted(recs, key=lambda r: (r["scenario"], r["variant"]["name"], r["seed"]))


def _base(job: Job) -> dict:
    spec, v = job.spec, job.spec.variant
    return {"key": spec.key, "scenario": spec.scenario, "seed": spec.seed,
            "variant": {"name": v.name, "controller": v.controller, "adaptation": v.adaptation,
                        "fixed_scale": v.fixed_scale},
            "overrides": list(job.overrides), "code": job.code,
            **({"fixed_bound": job.fixed} if job.fixed is not None else {})}


def failed_record(job: Job, error: str, wall_s: float = 0.0) -> dict:
    lines = error.strip().splitlines()
    return {**_base(job), "status": "failed", "error": lines[0] if lines else "",
            "log_tail": lines[-20:], "wall_s": round(wall_s, 2),
            "finished_unix_s": round(time.time(), 1)}


def not_completed(summary: dict) -> str:
    return (f"the mission was not completed (final state {summary.get('final_state')}, "
            f"stop reason: {summary.get('stop_reason') or 'none recorded'})")


def record_status(rec: dict) -> str:
    """"ok", "incomplete" or "failed"; an "ok" record of a flight that did not complete its
    mission (recorded so before the daemon's end state was checked) is "incomplete"."""
    status = rec.get("status")
    if status == "ok" and not mission_completed(rec.get("summary") or {}):
        return "incomplete"
    return status if status in ("ok", "incomplete") else "failed"


def flight_record(job: Job, summary: dict, measure, wall_s: float) -> dict:
    """The record of a flight the daemon ended: "ok" with ``measure()`` (the keys the pooled
    metrics read: details, series, ...) when the mission was completed, else "incomplete"
    with the daemon's final state and stop reason (and its summary, for the reader)."""
    rec = {**_base(job), "summary": summary, "final_state": summary.get("final_state"),
           "stop_reason": summary.get("stop_reason") or ""}
    if mission_completed(summary):
        rec.update(status="ok", **measure())
    else:
        rec.update(status="incomplete", error=not_completed(summary))
    return {**rec, "wall_s": round(wall_s, 2), "finished_unix_s": round(time.time(), 1)}


# ---------------------------------------------------------------- done or not


def dependencies(spec: RunSpec, specs: list[RunSpec]) -> list[RunSpec]:
    """The flights of ``specs`` whose records ``spec``'s bound comes from."""
    return [d for d in specs if spec.depends_on is not None and d.scenario == spec.scenario
            and d.variant.name == spec.depends_on]


def fixed_bound(spec: RunSpec, specs: list[RunSpec], out: Path) -> dict | None:
    """The bound of a fixed-bound spec: its scale times the elementwise largest bound of
    every one of the scenario's Robust EPC flights, {"delta_x", "from": their keys}. None
    unless every one of them is recorded "ok" (a bound from some of them is another bound),
    or when none logged its tube."""
    bounds, keys = [], []
    for d in dependencies(spec, specs):
        rec = read_record(d.record_path(out))
        if rec is None or record_status(rec) != "ok":
            return None
        if rec.get("tube_max_delta_x"):
            bounds.append(rec["tube_max_delta_x"])
            keys.append(d.key)
    if not bounds:
        return None
    top = np.max(np.array(bounds, dtype=float), axis=0)
    return {"delta_x": [round(float(v), 6) for v in spec.variant.fixed_scale * top],
            "from": keys}


def _same_bound(a: dict | None, b: dict | None) -> bool:
    return (a is not None and b is not None and len(a["delta_x"]) == len(b["delta_x"])
            and bool(np.allclose(a["delta_x"], b["delta_x"], rtol=0.0, atol=1e-9)))


def why_not_done(spec: RunSpec, specs: list[RunSpec], out: Path, code: dict | None = None,
                 refly_other_code: bool = True) -> str | None:
    """Why ``spec`` has to be flown (again), or None when its record stands: "not flown",
    "failed", "incomplete", "other settings" (the record's overrides are not the spec's),
    "other code" (``code`` given and ``refly_other_code``), "other bound" (a fixed-bound
    flight whose Robust EPC flights now give another bound, or not all of them are "ok")."""
    rec = read_record(spec.record_path(out))
    if rec is None:
        return "not flown"
    if record_status(rec) != "ok":
        return record_status(rec)
    if rec.get("overrides") != spec.overrides():
        return "other settings"
    if code is not None and refly_other_code and record_source(rec) != code["source"]:
        return "other code"
    if spec.depends_on is not None and not _same_bound(rec.get("fixed_bound"),
                                                       fixed_bound(spec, specs, out)):
        return "other bound"
    return None


def is_done(spec: RunSpec, out: Path, specs: list[RunSpec] = (), code: dict | None = None,
            refly_other_code: bool = True) -> bool:
    return why_not_done(spec, list(specs) or [spec], out, code, refly_other_code) is None


def record_source(rec: dict) -> str | None:
    """The source hash of the code a record was flown with (None: flown before it was kept)."""
    return (rec.get("code") or {}).get("source")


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


def measured(truth: list[dict], control: list[dict], tube: list[dict], vmax: list[float],
             fixed_delta_x=None) -> dict:
    """The pooled keys of an "ok" record, from the flight's truth, control and tube logs."""
    from repc_companion.demo.metrics import flight_details

    details = flight_details(truth, mission_laps(control), vmax, with_series=True)
    t = tube_summary(tube)
    series = details.pop("series", {})
    series["tube"] = t["series"]
    return {"vel_max_m_s": vmax,
            "fixed_delta_x": None if fixed_delta_x is None else _rounded(fixed_delta_x, 5),
            "details": details, "tube_max_delta_x": t["max_delta_x"], "series": series}


def execute(job: Job) -> dict:
    """Fly one job (in a worker process), write and return its record; never raises."""
    from repc_companion.demo.run import fly
    from repc_companion.telemetry.mcap_log import read_channels

    spec, t0 = job.spec, time.monotonic()
    try:
        sets = list(job.overrides)
        fixed_delta_x = None
        if job.fixed is not None:
            fixed_delta_x = pad_bound(spec.scenario, sets, job.fixed["delta_x"])
            sets.append("controller.fixed_delta_x="
                        + json.dumps([float(v) for v in fixed_delta_x]))
        args = argparse.Namespace(scenario=spec.scenario, controller=spec.variant.controller,
                                  seed=spec.seed, set=sets, state_dir=None, realtime=False,
                                  flavour="px4", timeout=job.timeout_s, log=None)
        with tempfile.TemporaryDirectory(prefix="repc-eval-") as tmp:
            work = Path(tmp)
            summary = fly(args, work)

            def measure():
                daemon = read_channels(work / "daemon.mcap")
                return measured(_channel(read_channels(work / "truth.mcap"), "/truth"),
                                _channel(daemon, "/control"), _channel(daemon, "/tube"),
                                _vmax(work / "daemon.yaml"), fixed_delta_x)

            rec = flight_record(job, summary, measure, time.monotonic() - t0)
    except Exception as exc:                      # recorded, retried by the next invocation
        text = str(exc) if isinstance(exc, RuntimeError) else traceback.format_exc()
        rec = failed_record(job, text, time.monotonic() - t0)
    write_record(spec.record_path(job.out), rec)
    return rec


def pad_bound(scenario: str, overrides: list[str], delta_x) -> list[float]:
    """The logged tube carries the six translational states; the controller's model may carry
    more (the attitude-lag model, n = 9: thrust-acceleration states, no state constraints).
    Those get a zero fixed bound."""
    from repc_companion.config import build_settings
    from repc_companion.demo.run import _overrides, demo_config

    cfg = demo_config(scenario, "robust-epc", 0, 0, Path(tempfile.gettempdir()), False,
                      "px4", _overrides(overrides))
    n = build_settings(cfg).model.n
    return [float(v) for v in delta_x][:n] + [0.0] * max(0, n - len(delta_x))


def _channel(channels: dict, suffix: str) -> list[dict]:
    return next((v for k, v in channels.items() if k.endswith(suffix)), [])


def _vmax(cfg_path: Path) -> list[float]:
    import yaml

    return [float(v) for v in yaml.safe_load(cfg_path.read_text())["constraints"]["vel_max_m_s"]]


# ---------------------------------------------------------------- the campaign


class Progress:
    """One line per finished flight (rewritten in place on a terminal)."""

    def __init__(self, total: int, skipped: int, jobs: int, stream=sys.stderr,
                 again: dict | None = None):
        self.total, self.done, self.jobs, self.stream = total, skipped, jobs, stream
        self.t0 = time.monotonic()
        self.walls: list[float] = []
        self.tty = stream.isatty()
        if skipped:
            self._emit(f"{skipped} of {total} flights already finished (not redone)", end="\n")
        again = {k: v for k, v in (again or {}).items() if k != "not flown"}
        if again:
            self._emit("flown again: " + ", ".join(f"{n} {why}" for why, n in again.items()),
                       end="\n")

    def finished(self, rec: dict, running: int) -> None:
        self.done += 1
        self.walls.append(rec.get("wall_s", 0.0))
        left = self.total - self.done
        eta = left * float(np.mean(self.walls)) / self.jobs
        el = time.monotonic() - self.t0
        self._emit(f"[{self.done:3d}/{self.total}] {rec['key']:44s} {rec['status']:10s} "
                   f"{rec.get('wall_s', 0):5.0f} s | {running} running | "
                   f"{el / 60:4.1f} min elapsed, ~{eta / 60:.1f} min left",
                   end="" if self.tty and left else "\n")

    def kept(self, key: str, running: int) -> None:
        """A fixed-bound flight whose bound came out as before: its record stands."""
        self.finished({"key": key, "status": "kept", "wall_s": 0.0}, running)
        self.walls.pop()

    def _emit(self, text: str, end: str) -> None:
        prefix = "\r\x1b[2K" if self.tty else ""
        self.stream.write(prefix + text + end)
        self.stream.flush()


def _not_flown_message(spec: RunSpec, specs: list[RunSpec], out: Path) -> str:
    """Why a fixed-bound flight was not flown (fixed_bound gave None)."""
    bad = []
    for d in dependencies(spec, specs):
        rec = read_record(d.record_path(out))
        status = record_status(rec) if rec else "not flown"
        if status != "ok":
            bad.append(f"seed {d.seed} ({status})")
    if not bad:
        return (f"not flown: no finished {spec.depends_on} flight in {spec.scenario} logged "
                "its tube to take the fixed bound from")
    return (f"not flown: its bound comes from every {spec.depends_on} flight in "
            f"{spec.scenario}, and {', '.join(bad)} did not finish")


def _collect(fut, job: Job) -> tuple[dict, bool]:
    """(record, the pool broke) of a flight's future: done, or lost with a broken pool."""
    died = True
    try:
        if fut.done():
            return fut.result(), False
        text = "the worker process flying it did not report after the pool broke"
    except BrokenProcessPool as exc:
        text = f"the worker process flying it died ({exc})"
    except Exception as exc:                      # e.g. an execute_fn that raised
        text, died = f"worker process failed: {exc!r}", False
    if died:
        text += "; the pool was rebuilt, the flight is retried by the next invocation"
    rec = failed_record(job, text)
    write_record(job.spec.record_path(job.out), rec)
    return rec, died


def run_plan(specs: list[RunSpec], out: Path, jobs: int, progress: bool = True,
             timeout_s: float = FLIGHT_TIMEOUT_S, execute_fn=None, code: dict | None = None,
             refly_other_code: bool = True, stats: dict | None = None) -> dict:
    """Fly every spec that is not done (:func:`why_not_done`); returns ``stats``:
    {"flown", "failed", "incomplete", "kept", "stopped", "wall_s"}, kept up to date while it
    runs (an interrupted caller still has the flights flown so far). ``code``: the identity
    new records carry and, with ``refly_other_code``, the one a record must have to be done.

    ``execute_fn(job) -> record`` (default :func:`execute`) runs in a worker process
    (spawned: it must be importable); it writes the record itself. A KeyboardInterrupt (or
    any exception) stops every worker and its flight, then goes on up.
    """
    execute_fn = execute_fn or execute
    out = Path(out)
    stats = {} if stats is None else stats
    stats.update(flown=0, failed=0, incomplete=0, kept=0, stopped=0, wall_s=0.0)

    def why(s):
        return why_not_done(s, specs, out, code, refly_other_code)

    # A dependent is settled at the start only with every dependency settled (one flown
    # again here may change its bound: it is decided once they are).
    reasons = {s.key: why(s) for s in specs if s.depends_on is None}
    settled = {k for k, r in reasons.items() if r is None}
    for s in specs:
        if s.depends_on is not None and all(d.key in settled for d in dependencies(s, specs)):
            reasons[s.key] = why(s)
            if reasons[s.key] is None:
                settled.add(s.key)
    pending = [s for s in specs if s.key not in settled]
    again: dict = {}
    for r in reasons.values():
        if r is not None:
            again[r] = again.get(r, 0) + 1
    prog = Progress(len(specs), len(settled), jobs, again=again) if progress else None
    if not pending:
        return stats
    t0 = time.monotonic()
    workers = Workers(jobs)
    running: dict = {}

    def settle(spec, rec):
        settled.add(spec.key)
        stats["failed"] += rec["status"] == "failed"
        stats["incomplete"] += rec["status"] == "incomplete"
        if prog:
            prog.finished(rec, len(running))

    def dispatch(s) -> str:
        """Start ``s`` ("started"), settle it without a flight ("settled"), leave it for
        later ("wait": a dependency still to fly) or find the pool broken ("broken")."""
        fixed = None
        if s.depends_on is not None:
            if any(d.key not in settled for d in dependencies(s, specs)):
                return "wait"
            pending.remove(s)
            if why(s) is None:                   # its bound came out as before
                settled.add(s.key)
                stats["kept"] += 1
                if prog:
                    prog.kept(s.key, len(running))
                return "settled"
            fixed = fixed_bound(s, specs, out)
            if fixed is None:
                job = Job.of(s, out, None, timeout_s, code)
                rec = failed_record(job, _not_flown_message(s, specs, out))
                write_record(s.record_path(out), rec)
                settle(s, rec)
                return "settled"
        else:
            pending.remove(s)
        job = Job.of(s, out, fixed, timeout_s, code)
        try:
            running[workers.submit(execute_fn, job)] = (s, job)
        except BrokenProcessPool:                # a worker died while idle
            pending.insert(0, s)
            return "broken"
        return "started"

    try:
        while pending or running:
            broken = moved = False
            for s in list(pending):
                if len(running) >= jobs:
                    break
                what = dispatch(s)
                broken = what == "broken"
                if broken:
                    break
                moved |= what != "wait"
            if running and not broken:
                # Never an unbounded wait: Python runs a signal's handler only when the main
                # thread wakes, and a Ctrl-C the kernel hands to another thread (the pool's)
                # does not wake it while the flights run on.
                done, _ = wait(running, timeout=WAKE_S, return_when=FIRST_COMPLETED)
                moved = True
                for fut in done:
                    s, job = running.pop(fut)
                    rec, died = _collect(fut, job)
                    broken |= died
                    stats["flown"] += 1
                    settle(s, rec)
            if broken:
                # Every flight in the pool dies with it: give the others a moment to report
                # theirs, record them, stop what is left of their sessions, start a new pool.
                wait(running, timeout=STOP_GRACE_S)
                for fut, (s, job) in list(running.items()):
                    del running[fut]
                    stats["flown"] += 1
                    settle(s, _collect(fut, job)[0])
                workers.restart()
            elif not running and not moved:
                break          # left: dependents of flights never settled (none)
            stats["wall_s"] = round(time.monotonic() - t0, 1)
    except BaseException:
        stats["stopped"] = len(running)
        workers.stop()
        raise
    else:
        workers.close()
    finally:
        stats["wall_s"] = round(time.monotonic() - t0, 1)
    return stats

