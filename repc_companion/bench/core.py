"""`repc-companion bench`: the Robust EPC decision against daqp and OSQP on the same QPs.

For each case a closed loop is flown with Robust EPC in it (the database grows online up to its
capacity, new controllers solved inline so the run is deterministic for a seed). The run is
flown twice with the same seed, which reproduces the same QPs: once in a tight loop and once
paced (each step waits for the next 10 ms deadline, as the 100 Hz loop does). The recorded QPs
(H, h, Gamma, gamma) are then replayed on a hot-started ``daqp.Model`` and a warm-started OSQP,
tight and paced. Figures: p50/p99 of the database decision (all, hits; a miss costs the scan
plus the intermediate controller), daqp, OSQP and the whole step (bounds + QP build +
decision), the hit rate from lap :data:`LATE_LAP` on (0-based; None, "-" in the table, when
the run has fewer laps: ``--quick`` flies 2, ``ground_robot`` 1) and over the whole run, and
max |u_database - u_daqp| over hits. ``tube_kernel``
says which implementation of the box bounds ran ("c": the compiled kernel, or "numpy").
``--varying-v`` gives every step a new measurement noise V (the configured one scaled by
1-1.2, as a real autopilot's reported covariance changes every sample; the SITL plant's stays
at the floor, so V is constant there).
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from repc_companion.bench.cases import CASES, DT_S, Case
from repc_companion.bench.pacing import Pacer
from repc_companion.control import kernels
from repc_companion.control.qp import DaqpBackend, OsqpBackend
from repc_companion.control.robust_epc import Estimate, RobustEPC

#: The hit rate once the database has seen the track: from this (0-based) lap on.
LATE_LAP = 2


def add_arguments(p) -> None:
    p.add_argument("--case", action="append", choices=sorted(CASES),
                   help="case to run (repeatable; default: all)")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--quick", action="store_true",
                   help="fewer laps and paced samples (a smoke run, not the reported figures)")
    p.add_argument("--no-paced", action="store_true", help="tight loop only")
    p.add_argument("--capacity", type=int, default=None,
                   help="database capacity override (>= 1)")
    p.add_argument("--varying-v", action="store_true",
                   help="a new measurement noise V every step (as from a real autopilot)")


def _pct(values) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"p50": None, "p99": None}
    return {"p50": round(float(np.percentile(v, 50)), 2),
            "p99": round(float(np.percentile(v, 99)), 2)}


def fly(case: Case, seed: int, paced: bool, record: bool, varying_v: bool = False):
    """One closed loop. Returns per-step rows (and the QPs when ``record``)."""
    rng = np.random.default_rng(seed)
    v_rng = np.random.default_rng(seed + 1)      # apart: the same flight with or without
    ctrl = RobustEPC(case.model, case.settings)
    x = case.x0.astype(float).copy()
    steps = round(case.duration_s / DT_S)
    rows, qps = [], []
    pacer = Pacer(paced, DT_S)
    n = case.model.n
    for k in range(steps):
        t = k * DT_S
        sig = case.estimate_sigma(x)
        meas = (case.settings.meas_noise * (1.0 + 0.2 * v_rng.uniform())) if varying_v \
            else None
        est = Estimate(x + rng.normal(0.0, 1.0, n) * sig, np.diag(sig ** 2), meas_cov=meas)
        ref = case.reference(t, case.settings.horizon)
        pacer.wait()
        res = ctrl.step(est, ref)
        tm = res.timings_us
        miss = not res.hit
        rows.append({
            "t": t, "lap": int(case.lap(t)), "hit": res.hit, "status": res.status.value,
            "query_us": tm.get("query_us", 0.0) + (tm.get("intermediate_us", 0.0) if miss
                                                    else 0.0),
            "step_us": tm["step_us"], "idx": res.controller_index,
            "u": res.u_sequence.copy() if (record and res.hit) else None,
        })
        if record and ctrl._prob is not None:
            qps.append((ctrl._ver, ctrl._prob.H, ctrl._prob.Gamma, *ctrl.last_qp))
        x = ctrl.disc.predict(x, res.u_applied) + rng.normal(0.0, 1.0, n) * case.process_sigma
    return ctrl, rows, qps


def replay(qps, backend, paced: bool):
    """Solve each recorded QP on one backend instance (hot/warm start across steps)."""
    times, sols = [], []
    pacer = Pacer(paced, DT_S)
    for ver, H, G, h, g in qps:
        backend.setup(H, G, key=ver)
        pacer.wait()
        t0 = time.perf_counter_ns()
        sol = backend.solve(h, g)
        times.append((time.perf_counter_ns() - t0) / 1e3)
        sols.append(sol.z if sol.ok else None)
    return times, sols


def hit_rates(rows: list[dict]) -> dict:
    """``hit_rate`` from lap :data:`LATE_LAP` on (None when no step reached it),
    ``hit_rate_all`` over every step, ``laps`` flown."""
    late = [r["hit"] for r in rows if r["lap"] >= LATE_LAP]
    return {"hit_rate": round(sum(late) / len(late), 4) if late else None,
            "hit_rate_all": round(sum(r["hit"] for r in rows) / len(rows), 4) if rows else None,
            "laps": max((r["lap"] for r in rows), default=-1) + 1}


def run_case(name: str, seed: int, quick: bool, paced_too: bool, capacity=None,
             varying_v: bool = False) -> list[dict]:
    case = CASES[name](**({"laps": 2} if quick and name != "ground_robot" else {}))
    if capacity is not None:
        import dataclasses
        case.settings = dataclasses.replace(case.settings, capacity=capacity)
    out = []
    ctrl, rows, qps = fly(case, seed, paced=False, record=True, varying_v=varying_v)
    _, daqp_sols = replay(qps, DaqpBackend(), paced=False)
    diff = 0.0
    for row, ref in zip(rows, daqp_sols):
        if row["u"] is not None and ref is not None:
            diff = max(diff, float(np.max(np.abs(row["u"] - ref))))
    modes = [False, True] if paced_too else [False]
    for paced in modes:
        if paced:
            ctrl_p, rows_p, _ = fly(case, seed, paced=True, record=False, varying_v=varying_v)
        else:
            ctrl_p, rows_p = ctrl, rows
        sample = qps if not (paced and quick) else qps[:: max(1, len(qps) // 300)]
        daqp_us, _ = replay(sample, DaqpBackend(), paced)
        osqp_us, _ = replay(sample, OsqpBackend(eps=1e-5), paced)
        out.append({
            "case": name, "capacity": case.settings.capacity, "db_size": len(ctrl_p.db),
            "paced": paced, "steps": len(rows_p), **hit_rates(rows_p),
            "epc_query_us": _pct([r["query_us"] for r in rows_p]),
            "epc_hit_us": _pct([r["query_us"] for r in rows_p if r["hit"]]),
            "epc_miss_us": _pct([r["query_us"] for r in rows_p if not r["hit"]]),
            "daqp_us": _pct(daqp_us), "osqp_us": _pct(osqp_us),
            "step_us": _pct([r["step_us"] for r in rows_p]),
            "max_abs_diff": diff,
            "derived": ctrl_p.stats["derived"], "added": ctrl_p.stats["added"],
            # which box-bound / covariance-check implementation ran (control/kernels.py)
            "tube_kernel": ctrl_p.kernel_impl, "varying_v": varying_v,
        })
    return out


def _validate(args) -> None:
    from repc_companion.cli import UserError

    if args.capacity is not None and args.capacity < 1:
        raise UserError(f"--capacity must be >= 1, got {args.capacity}")


def run(args) -> int:
    _validate(args)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    names = args.case or list(CASES)
    results = []
    for name in names:
        results.extend(run_case(name, args.seed, args.quick, not args.no_paced, args.capacity,
                                args.varying_v))
    if args.json:
        print(json.dumps(results, indent=1))
        return 0
    late = f"hit>={LATE_LAP}"
    head = (f"{'case':18s} {'paced':5s} {'db':>4s} {late:>6s} {'hit all':>7s} "
            f"{'query p50/p99':>15s} "
            f"{'hit p50/p99':>15s} {'daqp p50/p99':>15s} {'osqp p50/p99':>15s} "
            f"{'step p50/p99':>15s} {'max|du|':>8s}")
    print(head)
    for r in results:
        def f(d):
            return f"{d['p50']:.0f}/{d['p99']:.0f}" if d["p50"] is not None else "-"
        rate = "-" if r["hit_rate"] is None else f"{r['hit_rate']:.3f}"
        print(f"{r['case']:18s} {r['paced']!s:5s} {r['db_size']:4d} {rate:>6s} "
              f"{r['hit_rate_all']:7.3f} "
              f"{f(r['epc_query_us']):>15s} {f(r['epc_hit_us']):>15s} {f(r['daqp_us']):>15s} "
              f"{f(r['osqp_us']):>15s} {f(r['step_us']):>15s} {r['max_abs_diff']:8.1e}")
    print(f"times in microseconds; {late}: hit rate from lap {LATE_LAP} on (0-based; - when "
          f"the run has fewer than {LATE_LAP + 1} laps); hit all: over the whole run")
    print(f"tube box bounds + covariance check: {kernels.describe()}")
    return 0
