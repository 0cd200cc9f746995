"""A stand-in for one flight (importable by the runner's spawned workers): writes a record
from the spec alone. A seed listed in ``<out>/fail_once`` fails the first time it is flown."""

from __future__ import annotations

import json
from pathlib import Path

from repc_companion.evaluate.runner import _base, failed_record, write_record


def fake_execute(spec, out, fixed_delta_x=None, timeout_s=0.0):
    out = Path(out)
    with open(out / "calls.txt", "a") as f:
        f.write(spec.key + "\n")
    flag = out / "fail_once"
    fail = flag.exists() and str(spec.seed) in flag.read_text().split()
    if fail:
        flag.write_text(" ".join(s for s in flag.read_text().split() if s != str(spec.seed)))
        rec = failed_record(spec, "the daemon did not finish cleanly (exit 1); its log:\nboom")
    else:
        rec = {**_base(spec), "status": "ok", "wall_s": 0.01,
               "fixed_delta_x": fixed_delta_x,
               "tube_max_delta_x": [0.01, 0.01, 0.01, 0.1 + 0.01 * spec.seed, 0.1, 0.1]}
    write_record(spec.record_path(out), rec)
    return json.loads(json.dumps(rec))
