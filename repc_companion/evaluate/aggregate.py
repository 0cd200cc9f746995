"""Pool the flight records per (scenario, variant): violations, per-constraint frequency with
binomial confidence intervals, per-lap tracking and cross-track error, database and
intermediate-controller use, compute-time statistics."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
#: Controllers with a chance constraint (alpha): their per-row frequencies are judged.
CHANCE_CONSTRAINED = ("robust-epc", "rmpc", "fixed-bound")


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Exact (Clopper-Pearson) two-sided interval of a binomial proportion k/n."""
    if n <= 0:
        return 0.0, 1.0
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def wilson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n."""
    if n <= 0:
        return 0.0, 1.0
    z = float(stats.norm.ppf(1 - (1 - confidence) / 2))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (0.0 if k == 0 else max(0.0, c - h)), (1.0 if k == n else min(1.0, c + h))


#: Record statuses other than "ok": never pooled, listed as missing.
NOT_POOLED = ("failed", "incomplete")


def group(records: list[dict]) -> dict[tuple[str, str], dict]:
    """{(scenario, variant): {"ok": [...], "failed": [...], "incomplete": [...]}}, in record
    order (an unknown status counts as failed)."""
    from repc_companion.evaluate.runner import record_status

    out: dict = defaultdict(lambda: {"ok": [], "failed": [], "incomplete": []})
    for r in records:
        out[(r["scenario"], r["variant"]["name"])][record_status(r)].append(r)
    return dict(out)


def missing(entry: dict) -> list[dict]:
    """The group's flights left out of every pooled number: seed, status and why."""
    from repc_companion.evaluate.runner import not_completed

    return sorted(({"seed": r["seed"], "status": status,
                    "why": r.get("error") or not_completed(r.get("summary") or {})}
                   for status in NOT_POOLED for r in entry.get(status, [])),
                  key=lambda m: m["seed"])


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _lap_means(recs: list[dict], key: str, axis: int | None = None) -> list:
    """Per lap, the mean over flights of ``lap[key]`` (component ``axis`` if given)."""
    n = max((len(r["details"]["laps"]) for r in recs), default=0)
    out = []
    for k in range(n):
        vals = []
        for r in recs:
            laps = r["details"]["laps"]
            if k < len(laps):
                v = laps[k][key]
                vals.append(v[axis] if axis is not None and v is not None else v)
        out.append(_mean(vals))
    return out


def row_frequencies(recs: list[dict], alpha: float | None) -> list[dict]:
    """Per half-plane row: violating steps k of n pooled over flights, k/n, CP and Wilson."""
    if not recs:
        return []
    rows = recs[0]["details"]["rows"]
    n = sum(r["details"]["steps"] for r in recs)
    out = []
    for j, name in enumerate(rows):
        k = sum(r["details"]["row_violating_steps"][j] for r in recs)
        lo, hi = clopper_pearson(k, n)
        wl, wh = wilson(k, n)
        out.append({"row": name, "k": k, "n": n, "freq": k / n if n else None,
                    "cp_low": lo, "cp_high": hi, "wilson_low": wl, "wilson_high": wh,
                    "alpha": alpha,
                    "consistent": None if alpha is None else bool(lo <= alpha)})
    return out


def _timing(recs: list[dict], channel: str, part: str) -> dict:
    st = [r["details"][channel].get(part) or {} for r in recs]
    st = [s for s in st if s.get("n")]
    n = sum(s["n"] for s in st)
    if not n:
        return {"n": 0}
    mean = sum(s["mean"] * s["n"] for s in st) / n
    var = sum((s["std"] ** 2 + (s["mean"] - mean) ** 2) * s["n"] for s in st) / n
    return {"n": n, "mean": mean, "std": float(np.sqrt(var)),
            "p50": float(np.median([s["p50"] for s in st])),
            "p99": float(np.median([s["p99"] for s in st])), "max": max(s["max"] for s in st)}


def alpha_of(rec: dict) -> float | None:
    for item in rec.get("overrides", []):
        if item.startswith("controller.alpha="):
            return float(item.split("=", 1)[1])
    from repc_companion.demo.scenarios import SCENARIOS

    return SCENARIOS.get(rec["scenario"], {}).get("controller", {}).get("alpha", 0.001)


def summarize(entry: dict) -> dict:
    """The pooled numbers of one (scenario, variant) group: its "ok" flights only (the
    others are counted, and listed in "missing")."""
    from repc_companion.evaluate.runner import mission_completed

    recs, failed = entry["ok"], entry["failed"]
    incomplete = entry.get("incomplete", [])
    s = [r["summary"] for r in recs]
    anyone = (recs or failed or incomplete)[0]
    head = {"runs": len(recs), "failed": len(failed), "incomplete": len(incomplete),
            "seeds": [r["seed"] for r in recs], "failed_seeds": [r["seed"] for r in failed],
            "incomplete_seeds": [r["seed"] for r in incomplete], "missing": missing(entry),
            "controller": anyone["variant"].get("controller")}
    if not recs:
        return head
    alpha = alpha_of(recs[0]) if head["controller"] in CHANCE_CONSTRAINED else None
    n_laps = max(len(r["details"]["laps"]) for r in recs)
    return {
        **head,
        "completed": sum(mission_completed(x) for x in s),
        "violating_steps": [x["violating_steps"] for x in s],
        "violations": [x["violations"] for x in s],
        "max_violation": [x["max_violation"] for x in s],
        "tracking_rms_m": [x["tracking_rms_m"] for x in s],
        "tracking_abs_mean_m": [r["details"].get("tracking_abs_mean_m") for r in recs],
        "tracking_abs_max_m": [r["details"].get("tracking_abs_max_m") for r in recs],
        "db_size": [x["db_size"] for x in s], "hits": [x["hits"] for x in s],
        "misses": [x["misses"] for x in s],
        "controllers_used": [r["details"]["controllers_used"] for r in recs],
        "intermediate_per_lap": [_mean([r["details"]["laps"][k]["intermediate_steps"]
                                        for r in recs if k < len(r["details"]["laps"])])
                                 for k in range(n_laps)],
        "tracking_rms_per_lap": _lap_means(recs, "tracking_rms_m"),
        "cross_track_rms_per_lap": _lap_means(recs, "cross_track_rms_m"),
        "cross_track_mean_per_lap": [_lap_means(recs, "cross_track_mean_m", i)
                                     for i in range(3)],
        "cross_track_std_per_lap": [_lap_means(recs, "cross_track_std_m", i) for i in range(3)],
        # per flight, per lap (north, east, down): a claim on each flight, not on the mean
        "cross_track_mean_by_flight": [[lap["cross_track_mean_m"] for lap in r["details"]["laps"]]
                                       for r in recs],
        "cross_track_std_by_flight": [[lap["cross_track_std_m"] for lap in r["details"]["laps"]]
                                      for r in recs],
        "rows": row_frequencies(recs, alpha),
        "status_steps": _sum_dicts([r["details"].get("status_steps", {}) for r in recs]),
        "query_us": {p: _timing(recs, "query_us", p) for p in ("all", "hit", "intermediate")},
        "cycle_us": {p: _timing(recs, "cycle_us", p) for p in ("all", "hit", "intermediate")},
        "fixed_delta_x": recs[0].get("fixed_delta_x"),
        "tube_max_delta_x": [r.get("tube_max_delta_x") for r in recs],
        "wall_s": [r["wall_s"] for r in recs],
    }


def _sum_dicts(ds: list[dict]) -> dict:
    out: dict = {}
    for d in ds:
        for k, v in d.items():
            out[k] = out.get(k, 0) + v
    return out


def summarize_all(records: list[dict]) -> dict[tuple[str, str], dict]:
    return {k: summarize(v) for k, v in group(records).items()}
