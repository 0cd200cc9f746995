"""`repc-companion bench-db`: what the experience table costs the control loop when it changes.

Per table size (entries of ``--active-rows`` constraint rows, random importances), timed paced
(each call right after a sleep to the next 10 ms deadline, as in the 100 Hz loop) and in a
tight loop, figures in microseconds (p50 / p99):

* ``db messages``: the ``db`` message and the ``db/snapshot`` reply the daemon builds in the
  loop's thread after a cycle that changed the table (``schema.db_messages``);
* ``snapshot``: the save's copy of the table, taken in the loop's thread when a save is due
  (``ExperienceDatabase.snapshot``), next to ``to_dict`` (what a save once took there);
* ``save encode``: in the saver thread, the longest stretch it holds the interpreter (one
  chunk of ``persistence.encode_database``, between two gate waits) against one
  ``json.dumps`` of the whole table; the loop's thread waits up to that long for the
  interpreter after a system call.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from repc_companion.bench.pacing import time_calls
from repc_companion.control import persistence
from repc_companion.control.database import ExperienceDatabase
from repc_companion.telemetry import schema

_SIGNATURE = {"n": 6, "m": 3, "horizon": 25, "state_rows": 6, "input_rows": 6,
              "constraint_rows_sha256": "0" * 64}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", default="50,300,1000",
                        help="table sizes (entries), comma-separated (default 50,300,1000)")
    parser.add_argument("--active-rows", type=int, default=12,
                        help="constraint rows per entry (default 12)")
    parser.add_argument("--samples", type=int, default=200, help="paced samples per case")
    parser.add_argument("--tight-samples", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)


def table(size: int, active_rows: int, seed: int) -> ExperienceDatabase:
    """A full table of ``size`` distinct active sets of ``active_rows`` rows out of 300."""
    rng = np.random.default_rng(seed)
    db = ExperienceDatabase(capacity=size)
    while len(db) < size:
        active = rng.choice(300, size=active_rows, replace=False).tolist()
        eid, _ = db.add(active, now=float(len(db)))
        if eid >= 0:
            db.get(eid).importance = float(rng.uniform(0.0, 100.0))
            db.get(eid).hits = int(rng.integers(0, 50))
    return db


def _pct(us: np.ndarray) -> str:
    return f"{np.percentile(us, 50):9.1f} {np.percentile(us, 99):9.1f}"


def _longest_hold_us(data: dict) -> float:
    """The longest gap between two gate waits (or the last one and the end) of one encode."""
    marks: list[float] = []

    class Gate:
        def wait(self):
            marks.append(time.perf_counter())

    persistence.encode_database(data, _SIGNATURE, Gate())
    marks.append(time.perf_counter())
    return float(np.max(np.diff(marks))) * 1e6 if len(marks) > 1 else 0.0


def _case_rows(db: ExperienceDatabase, args) -> list[tuple[str, str, str]]:
    def messages():
        schema.db_messages(1.0, revision=db.changes, capacity=db.capacity, rows=db.rows(),
                           layout=_SIGNATURE)

    payload = {"format": persistence.FORMAT, "version": persistence.VERSION,
               "signature": _SIGNATURE, "database": db.to_dict()}
    data = db.snapshot().to_dict()
    cases = [("db messages", messages), ("snapshot", db.snapshot), ("to_dict", db.to_dict),
             ("save encode: one json.dumps",
              lambda: json.dumps(payload, separators=(",", ":")))]
    out = [(name, _pct(time_calls(fn, args.samples, True)),
            _pct(time_calls(fn, args.tight_samples, False))) for name, fn in cases]
    holds = np.array([_longest_hold_us(data) for _ in range(max(1, args.samples // 10))])
    out.append((f"save encode: longest chunk ({persistence.ENCODE_CHUNK})", "", _pct(holds)))
    return out


def _validate(args) -> list[int]:
    from repc_companion.cli import UserError

    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--sizes must be comma-separated integers, got {args.sizes!r}") from None
    if not sizes or min(sizes) < 1:
        raise UserError(f"--sizes must list sizes >= 1, got {args.sizes!r}")
    for flag, value in (("--active-rows", args.active_rows), ("--samples", args.samples),
                        ("--tight-samples", args.tight_samples)):
        if value < 1:
            raise UserError(f"{flag} must be >= 1, got {value}")
    if args.active_rows > 300:
        raise UserError(f"--active-rows must be <= 300, got {args.active_rows}")
    return sizes


def run(args) -> int:
    sizes = _validate(args)
    print(f"{'entries':>7s}  {'case':34s} {'paced p50':>9s} {'p99':>9s} "
          f"{'tight p50':>9s} {'p99':>9s}   [us]")
    for size in sizes:
        db = table(size, args.active_rows, args.seed)
        for name, paced, tight in _case_rows(db, args):
            print(f"{size:7d}  {name:34s} {paced or ' ' * 19:19s} {tight}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m repc_companion.bench.database",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
