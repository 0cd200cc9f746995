"""The issue's acceptance points and the paper's claims R1-R6, checked against the pooled
records. Each check returns {"id", "title", "paper", "measured", "outcome", "criterion"};
outcome is "reproduces", "does not reproduce" or "not run". The criteria are fixed here,
before the numbers (never tuned to make a claim pass).

Only "ok" flights (the mission flown to its end) are pooled. The failed and incomplete flights
of the groups a claim rests on are named in its "measured" text (and its "missing" list): a
verdict from fewer flights than planned says so."""

from __future__ import annotations

import numpy as np

from repc_companion.evaluate.aggregate import CHANCE_CONSTRAINED

YES, NO, NOT_RUN = "reproduces", "does not reproduce", "not run"
#: The issue's bounds: Robust EPC's largest true violation, and "5x fewer violating steps".
MAX_VIOLATION_M_S = 0.1
FEWER_FACTOR = 5
#: A fixed-bound flight "tracks" when it completes and its mean tracking error stays below
#: half the circle's radius (1 m in vertical_circle_noise_low).
TRACK_MEAN_ERROR_M = 0.5
#: "near zero-mean" (A3, the paper's Fig. 8): the last lap's signed cross-track error has
#: |mean| at most half its spread, or at most ZERO_MEAN_ABS_M. A lap mean under the plant's
#: turbulence (crosswind_linear: 0.3 m/s, 0.8 s correlation, against ~4 s laps) scatters by
#: about 1 cm from lap to lap, so a smaller mean is not resolved by one flight; 2 cm is twice
#: that. With a 1-cm std the ratio alone would ask for a 5-mm mean. ...
ZERO_MEAN_RATIO = 0.5
ZERO_MEAN_ABS_M = 0.02
#: ... and it is far below the unadapted offset: at most this fraction of the last-lap |mean|
#: of EPC without adaptation (the fraction the closed-loop tests of tests/adaptation ask for).
UNADAPTED_FRACTION = 0.1
#: A2: the plant injects its extra position noise below this altitude
#: (sim/repc_sim/scenarios/vertical_circle_noise_low.yaml, noise_regions).
NOISE_BELOW_ALT_M = 1.0


def _g(groups, scenario, variant):
    g = groups.get((scenario, variant))
    return g if g and g["runs"] else None


def _claim(id_, title, paper, measured, ok, criterion, missing=()):
    """``missing``: the flights left out (failed, incomplete), appended to ``measured``."""
    outcome = NOT_RUN if ok is None else (YES if ok else NO)
    if missing:
        measured += f"; not pooled (failed or incomplete): {', '.join(missing)}"
    return {"id": id_, "title": title, "paper": paper, "measured": measured,
            "outcome": outcome, "criterion": criterion, "missing": list(missing)}


def _missing(groups, scenario, variants) -> list[str]:
    """The failed and incomplete flights of these groups ("robust-epc seed 1 incomplete")."""
    return [f"{v} seed {m['seed']} {m['status']}" for v in variants
            for m in (groups.get((scenario, v)) or {}).get("missing", [])]


def _fmt(x, spec=".3f", scale=1.0) -> str:
    """A number, or "n/a" when there is none (a flight without laps, hits, ...)."""
    return "n/a" if x is None else format(x * scale, spec)


def ordering(groups, scenario="linear_noise", min_seeds=10) -> dict:
    """Robust EPC max violation <= 0.1 m/s; violating steps >= 5x fewer than EPC's and R-MPC's
    (pooled over seeds, both baselines must violate)."""
    r, e, m = (_g(groups, scenario, v) for v in ("robust-epc", "epc", "rmpc"))
    lost = _missing(groups, scenario, ("robust-epc", "epc", "rmpc"))
    crit = (f"Robust EPC max true violation <= {MAX_VIOLATION_M_S} m/s and {FEWER_FACTOR} x "
            "its violating steps (all seeds) <= EPC's and <= R-MPC's, both > 0; "
            f">= {min_seeds} seeds each")
    if not (r and e and m):
        return _claim("A1", f"{scenario}: Robust EPC vs EPC vs R-MPC (N = 10)", "Fig. 12",
                      "missing flights", None, crit, lost)
    rs, es, ms = (sum(x["violating_steps"]) for x in (r, e, m))
    rmax = max(r["max_violation"])
    n = min(r["runs"], e["runs"], m["runs"])
    ok = (rmax <= MAX_VIOLATION_M_S and es > 0 and ms > 0 and FEWER_FACTOR * rs <= es
          and FEWER_FACTOR * rs <= ms)
    measured = (f"{n} seeds: violating steps Robust EPC {rs}, EPC {es}, R-MPC {ms}; max "
                f"violation {rmax:.3f} / {max(e['max_violation']):.3f} / "
                f"{max(m['max_violation']):.3f} m/s; flights with a violation "
                f"{sum(v > 0 for v in r['violations'])} / {sum(v > 0 for v in e['violations'])}"
                f" / {sum(v > 0 for v in m['violations'])} of {n}")
    return _claim("A1", f"{scenario}: Robust EPC vs EPC vs R-MPC (N = 10)",
                  "only Robust EPC satisfies the velocity constraints over 5 trials (Fig. 12)",
                  measured, ok and n >= min_seeds, crit, lost) | {
        "seeds": n, "enough_seeds": n >= min_seeds, "robust_steps": rs, "epc_steps": es,
        "rmpc_steps": ms, "robust_max_violation": rmax}


def tracks(g: dict) -> bool:
    """Every flight of the group completed with mean tracking error below the limit."""
    means = [float(np.linalg.norm(m)) if m and None not in m else np.inf
             for m in g["tracking_abs_mean_m"]]
    return g["completed"] == g["runs"] and max(means) <= TRACK_MEAN_ERROR_M


def _tube_samples(rec: dict) -> dict | None:
    """The logged tube of one flight joined with the truth at its samples: per tube sample the
    largest velocity bound over the horizon (T,) and the stage-1 bound (T, 3) in m/s, the true
    position (T, 3) and velocity (T, 3); None without a tube. Only samples inside the truth."""
    ser = rec.get("series") or {}
    tube = ser.get("tube") or {}
    if not tube.get("t_s") or not ser.get("t_s"):
        return None
    tt = np.asarray(ser["t_s"], dtype=float)
    tq = np.asarray(tube["t_s"], dtype=float)
    idx = np.clip(np.searchsorted(tt, tq), 0, len(tt) - 1)
    inside = (tq >= tt[0]) & (tq <= tt[-1])
    return {"dvel_max": np.asarray(tube["dvel_max"], dtype=float).max(axis=1)[inside],
            "dvel_stage1": np.asarray(tube["dvel_stage1"], dtype=float)[inside],
            "pos": np.asarray(ser["pos_ned_m"], dtype=float)[idx][inside],
            "vel": np.asarray(ser["vel_ned_m_s"], dtype=float)[idx][inside]}


def bound_by_region(records, scenario="vertical_circle_noise_low",
                    below_alt_m=NOISE_BELOW_ALT_M) -> dict:
    """Robust EPC's largest velocity bound (over the horizon, and at stage 1) inside and
    outside the noise region, pooled over its flights: does the bound vary at all?"""
    out = {"noisy": [], "quiet": [], "noisy_stage1": [], "quiet_stage1": []}
    for r in records:
        if (r["scenario"], r["variant"]["name"], r["status"]) != (scenario, "robust-epc", "ok"):
            continue
        ts = _tube_samples(r)
        if ts is None:
            continue
        noisy = -ts["pos"][:, 2] < below_alt_m
        for key, sel in (("noisy", noisy), ("quiet", ~noisy)):
            if sel.any():
                out[key].append(float(ts["dvel_max"][sel].max()))
                out[key + "_stage1"].append(float(ts["dvel_stage1"][sel].max()))
    return {k: max(v) if v else None for k, v in out.items()}


def fixed_bound(groups, scenario="vertical_circle_noise_low", records=()) -> dict:
    crit = ("Robust EPC's mean |y| error < the largest fixed-bound variant that tracks "
            f"(completes, mean error norm <= {TRACK_MEAN_ERROR_M} m); the x1.00 variant (the "
            "largest bound Robust EPC applied) does not track or is infeasible (a step with "
            "an empty tightened set)")
    r = _g(groups, scenario, "robust-epc")
    names = sorted((k[1] for k in groups if k[0] == scenario
                    and k[1].startswith("fixed-bound-x")),
                   key=lambda name: -float(name.rsplit("x", 1)[1]))
    fixed = [(name, groups[(scenario, name)]) for name in names
             if groups[(scenario, name)]["runs"]]
    lost = _missing(groups, scenario, ("robust-epc", *names))
    if not r or not fixed:
        return _claim("A2", f"{scenario}: belief propagation vs fixed bounds", "Fig. 14",
                      "missing flights", None, crit, lost)
    ry = _mean_axis(r["tracking_abs_mean_m"], 1)
    parts = [f"Robust EPC mean/max |y| error {ry:.3f} / "
             f"{_max_axis(r['tracking_abs_max_m'], 1):.3f} m"]
    reg = bound_by_region(records, scenario)
    if reg["noisy"] is not None and reg["quiet"] is not None:
        parts.append(f"its largest velocity bound below / above {NOISE_BELOW_ALT_M:g} m "
                     f"altitude {reg['noisy']:.3f} / {reg['quiet']:.3f} m/s (stage 1: "
                     f"{reg['noisy_stage1']:.3f} / {reg['quiet_stage1']:.3f})")
    best = None
    for name, g in fixed:
        dv = g["fixed_delta_x"][3] if g["fixed_delta_x"] else float("nan")
        infeasible = g["status_steps"].get("tightened_empty", 0)
        t = tracks(g)
        parts.append(f"{name} (velocity bound {dv:.3f} m/s): "
                     f"{'tracks' if t else 'does not track'}, mean/max |y| "
                     f"{_mean_axis(g['tracking_abs_mean_m'], 1):.3f} / "
                     f"{_max_axis(g['tracking_abs_max_m'], 1):.3f} m, "
                     f"{infeasible} infeasible (tightened set empty) and "
                     f"{g['status_steps'].get('intermediate', 0)} intermediate steps")
        if t and best is None:
            best = (name, g)
    top = dict(fixed).get("fixed-bound-x1.00")
    top_fails = top is not None and (not tracks(top) or
                                     top["status_steps"].get("tightened_empty", 0) > 0)
    beats = best is not None and ry < _mean_axis(best[1]["tracking_abs_mean_m"], 1)
    return _claim("A2", f"{scenario}: belief propagation vs fixed bounds",
                  "true upper bound (0.53 m/s) fails to track; Robust EPC mean/max y error "
                  "0.22 / 0.41 m vs 0.24 / 0.51 m for the fixed 0.40 m/s bound (Fig. 14)",
                  "; ".join(parts), bool(top_fails and beats), crit, lost) | {
        "best_tracking_fixed": best[0] if best else None, "top_fails": top_fails,
        "bound_by_region": reg}


def _mean_axis(vals, i):
    xs = [v[i] for v in vals if v and v[i] is not None]
    return float(np.mean(xs)) if xs else float("nan")


def _max_axis(vals, i):
    xs = [v[i] for v in vals if v and v[i] is not None]
    return float(np.max(xs)) if xs else float("nan")


def near_zero_mean(mean_m: float, std_m: float) -> bool:
    """|mean| <= max(ZERO_MEAN_ABS_M, ZERO_MEAN_RATIO x std) (one flight's lap, one axis)."""
    return abs(mean_m) <= max(ZERO_MEAN_ABS_M, ZERO_MEAN_RATIO * std_m)


def _last_lap(g: dict, axis: int) -> list[tuple[float, float]]:
    """(mean, std) of the signed cross-track error on ``axis`` in each flight's last lap."""
    out = []
    for means, stds in zip(g["cross_track_mean_by_flight"], g["cross_track_std_by_flight"]):
        if means and stds and means[-1][axis] is not None and stds[-1][axis] is not None:
            out.append((means[-1][axis], stds[-1][axis]))
    return out


def zero_mean(groups, scenario="crosswind_linear", axis=0) -> dict:
    crit = ("for EPC+LWPR and EPC+ISSGPR, every flight: the signed cross-track error along "
            "the wind (north) in the last lap has |mean| <= max("
            f"{ZERO_MEAN_ABS_M * 100:g} cm, {ZERO_MEAN_RATIO} x its std) and <= "
            f"{UNADAPTED_FRACTION} x the last-lap |mean| of EPC without adaptation "
            "(epc-none, must be flown)")
    parts, oks = [], []
    none = _g(groups, scenario, "epc-none")
    offset_m = (float(np.mean([abs(mu) for mu, _ in _last_lap(none, axis)]))
              if none and _last_lap(none, axis) else None)
    variants = ("epc-none", "epc-observer", "epc-lwpr", "epc-issgpr", "reactive")
    for v in variants:
        g = _g(groups, scenario, v)
        if not g:
            continue
        m, s = g["cross_track_mean_per_lap"][axis], g["cross_track_std_per_lap"][axis]
        parts.append(f"{v}: mean per lap " + (", ".join(_fmt(x, "+.1f", 100) for x in m)
                                              + " cm (std last lap "
                                              + f"{_fmt(s[-1], '.1f', 100)} cm)"
                                              if m else "none (no laps)"))
        if v in ("epc-lwpr", "epc-issgpr"):
            last = _last_lap(g, axis)
            oks.append(bool(last) and all(near_zero_mean(mu, sd) for mu, sd in last)
                       and offset_m is not None
                       and all(abs(mu) <= UNADAPTED_FRACTION * offset_m for mu, _ in last))
    ok = all(oks) if len(oks) == 2 and offset_m is not None else None
    if offset_m is not None:
        parts.append(f"unadapted last-lap |mean| {offset_m * 100:.1f} cm")
    return _claim("A3", f"{scenario}: cross-track error per adaptation strategy",
                  "all three low; LWPR and ISSGPR zero-mean as they accumulate experience "
                  "(Fig. 8)", "; ".join(parts) or "missing flights", ok, crit,
                  _missing(groups, scenario, variants))


def fan(groups, scenario="fan_wind_circle") -> dict:
    crit = ("Robust EPC (ISSGPR): lap-3 cross-track RMS < lap 1 (mean over seeds); every flight "
            f"<= 1 violation event, max <= {MAX_VIOLATION_M_S} m/s")
    g = _g(groups, scenario, "robust-epc")
    lost = _missing(groups, scenario, ("robust-epc", "robust-epc-lwpr", "robust-epc-none"))
    if not g:
        return _claim("A4", f"{scenario}: tracking over laps, violations", "Table 2, Fig. 19",
                      "missing flights", None, crit, lost)
    xr = g["cross_track_rms_per_lap"]
    means = g["cross_track_mean_per_lap"]
    stds = g["cross_track_std_per_lap"]

    def lap(k):
        axes = ", ".join(f"{a} {_fmt(means[i][k], '+.3f')}/{_fmt(stds[i][k])}"
                         for i, a in enumerate("xyz"))
        return f"lap {k + 1}: RMS {_fmt(xr[k])} m, mean/std {axes}"

    laps = "; ".join(lap(k) for k in range(len(xr))) or "no laps"
    ok_v = max(g["violations"]) <= 1 and max(g["max_violation"]) <= MAX_VIOLATION_M_S
    ok = (len(xr) >= 3 and None not in (xr[0], xr[2]) and xr[2] < xr[0]) and ok_v
    others = [f"{v} cross-track RMS per lap " + " / ".join(
        _fmt(x) for x in o["cross_track_rms_per_lap"]) + f" m ({o['runs']} seeds)"
        for v in ("robust-epc-lwpr", "robust-epc-none") if (o := _g(groups, scenario, v))]
    return _claim("A4", f"{scenario}: tracking over laps, violations",
                  "cross-track error improves by lap 3 on all axes (Table 2: x mean/std 0.029/"
                  "0.089 -> 0.011/0.079 m); one violation of 0.09 m/s (Fig. 19)",
                  f"{g['runs']} seeds; {laps}; violation events per flight {g['violations']}, "
                  f"max {max(g['max_violation']):.3f} m/s"
                  + "".join(f"; {x}" for x in others), ok, crit, lost)


def bound_vs_speed_altitude(records, scenario="hexarotor_vo") -> dict:
    """Least-squares slope of Robust EPC's stage-1 north-velocity bound on |v_north| and
    altitude (joined at the logged tube samples), and Spearman correlations."""
    from scipy import stats

    xs = []
    for r in records:
        if (r["scenario"], r["variant"]["name"], r["status"]) != (scenario, "robust-epc", "ok"):
            continue
        ts = _tube_samples(r)
        if ts is not None:
            xs.append(np.c_[ts["dvel_stage1"][:, 0], np.abs(ts["vel"][:, 0]), -ts["pos"][:, 2]])
    return fit_bound(np.vstack(xs) if xs else np.zeros((0, 3)), stats)


def fit_bound(data: np.ndarray, stats) -> dict:
    """data (K, 3): bound, speed, altitude -> slopes and rank correlations."""
    if len(data) < 10:
        return {"n": len(data)}
    a = np.c_[np.ones(len(data)), data[:, 1], data[:, 2]]
    coef, *_ = np.linalg.lstsq(a, data[:, 0], rcond=None)
    return {"n": len(data), "slope_per_speed_s": float(coef[1]),
            "slope_per_altitude_1_s": float(coef[2]),
            "spearman_speed": float(stats.spearmanr(data[:, 0], data[:, 1])[0]),
            "spearman_altitude": float(stats.spearmanr(data[:, 0], data[:, 2])[0]),
            "bound_min": float(data[:, 0].min()), "bound_max": float(data[:, 0].max())}


def hexarotor(groups, records, scenario="hexarotor_vo") -> dict:
    crit = ("stage-1 north-velocity bound regressed on |v_north| and altitude: both slopes "
            f"> 0; Robust EPC max violation <= {MAX_VIOLATION_M_S} m/s and {FEWER_FACTOR} x its "
            "violating steps <= EPC's (> 0)")
    r, e = _g(groups, scenario, "robust-epc"), _g(groups, scenario, "epc")
    lost = _missing(groups, scenario, ("robust-epc", "epc"))
    fit = bound_vs_speed_altitude(records, scenario)
    if not (r and e) or fit["n"] < 10:
        return _claim("A5", f"{scenario}: VO-dependent bounds", "Figs. 28-30",
                      "missing flights", None, crit, lost)
    rs, es = sum(r["violating_steps"]), sum(e["violating_steps"])
    ok = (fit["slope_per_speed_s"] > 0 and fit["slope_per_altitude_1_s"] > 0
          and max(r["max_violation"]) <= MAX_VIOLATION_M_S and es > 0
          and FEWER_FACTOR * rs <= es)
    return _claim("A5", f"{scenario}: VO-dependent bounds",
                  "bounds grow with speed and altitude (Fig. 28); EPC repeatedly violates "
                  "(Fig. 29), Robust EPC satisfies (Fig. 30)",
                  f"bound {fit['bound_min']:.3f}..{fit['bound_max']:.3f} m/s; slope "
                  f"{fit['slope_per_speed_s']:+.4f} per m/s of speed (Spearman "
                  f"{fit['spearman_speed']:+.2f}), {fit['slope_per_altitude_1_s']:+.4f} per m "
                  f"of altitude (Spearman {fit['spearman_altitude']:+.2f}); violating steps "
                  f"Robust EPC {rs}, EPC {es} ({r['runs']} / {e['runs']} seeds); max violation "
                  f"{max(r['max_violation']):.3f} / {max(e['max_violation']):.3f} m/s",
                  ok, crit, lost) | {"fit": fit}


def frequency(groups) -> dict:
    crit = ("per half-plane row and chance-constrained controller: the 95% Clopper-Pearson "
            "interval of the per-step true violation frequency has its lower end <= alpha")
    rows = [(k, row) for k, g in sorted(groups.items()) if g["runs"] for row in g["rows"]
            if row["alpha"] is not None]
    lost = [f"{sc}/{x}" for (sc, v), g in sorted(groups.items())
            if g.get("controller") in CHANCE_CONSTRAINED for x in _missing(groups, sc, (v,))]
    if not rows:
        return _claim("A6", "per-constraint violation frequency vs alpha", "alpha = 0.001",
                      "no chance-constrained flights", None, crit, lost)
    bad = [f"{k[0]}/{k[1]} {row['row']}" for k, row in rows if not row["consistent"]]
    robust = [(k, row) for k, row in rows if k[1] == "robust-epc"]
    bad_robust = [f"{k[0]} {row['row']}" for k, row in robust if not row["consistent"]]
    return _claim("A6", "per-constraint violation frequency vs alpha",
                  "P(violation) <= alpha per constraint (0.001; 0.01 on the hexarotor)",
                  f"Robust EPC: {len(robust)} rows, above alpha with 95% confidence: "
                  + (", ".join(bad_robust) or "none") + "; every chance-constrained variant: "
                  + (", ".join(bad) or "none"), not bad_robust if robust else None,
                  crit + " (decided on Robust EPC's rows; the others are reported)", lost)


def all_claims(groups, records, min_seeds: int = 10) -> list[dict]:
    return [ordering(groups, min_seeds=min_seeds), fixed_bound(groups, records=records),
            zero_mean(groups), fan(groups), hexarotor(groups, records), frequency(groups)]


#: The control period (100 Hz): R2's real-time bound for a cycle.
PERIOD_US = 10_000.0


def _combine(*outcomes) -> str:
    if any(o == NOT_RUN for o in outcomes):
        return NOT_RUN if all(o == NOT_RUN for o in outcomes) else "partly (some not run)"
    return YES if all(o == YES for o in outcomes) else (
        NO if all(o == NO for o in outcomes) else "partly")


def _r2(ln, epc):
    if not ln:
        return "missing flights", None
    q, c = ln["query_us"]["hit"], ln["cycle_us"]["all"]
    qe = epc["query_us"]["hit"] if epc else {}
    if not q.get("n") or not c.get("n"):
        return "; ".join(text for n, text in (
            (q.get("n"), "linear_noise query (hits): n/a (no database hit)"),
            (c.get("n"), "whole cycle: n/a (no cycle timed)")) if not n), None
    meas = (f"linear_noise query (hits) mean {q['mean']:.0f} ± {q['std']:.0f} us, p99 "
            f"{q['p99']:.0f} us" + (f" (EPC {qe['mean']:.0f} ± {qe['std']:.0f} us)"
                                     if qe.get("n") else "")
            + f"; whole cycle p50 {c['p50']:.0f} us, p99 {c['p99']:.0f} us, max "
            f"{c['max']:.0f} us (lockstep, loaded machine)")
    return meas, q["mean"] < 1089.0 and c["p99"] < PERIOD_US


def _r3(ln, epc):
    if not ln:
        return "missing flights", None
    hit_rate = sum(ln["hits"]) / max(1, sum(ln["hits"]) + sum(ln["misses"]))
    meas = (f"linear_noise Robust EPC: {np.mean(ln['controllers_used']):.0f} controllers "
            f"used, db {np.mean(ln['db_size']):.0f} entries (EPC "
            + (f"{np.mean(epc['db_size']):.0f}" if epc else "-") + f"), hit rate "
            f"{hit_rate:.3f}, intermediate steps per lap "
            + (", ".join(_fmt(x, ".1f") for x in ln["intermediate_per_lap"]) or "none (no laps)"))
    ok = (hit_rate >= 0.95 and np.mean(ln["controllers_used"]) >= 2
          and (epc is None or np.mean(ln["db_size"]) > np.mean(epc["db_size"])))
    return meas, bool(ok)


def paper_claims(groups, acceptance: list[dict]) -> list[dict]:
    """R1-R6 of the paper, each from the flights that bear on it."""
    acc = {c["id"]: c for c in acceptance}
    robust = {k[0]: g for k, g in groups.items() if k[1] == "robust-epc" and g["runs"]}
    tried = {k[0]: g for k, g in groups.items() if k[1] == "robust-epc"}
    out = []
    # every Robust EPC flight counts: a failed or incomplete one is one that did not complete
    done = sum(g.get("completed", 0) for g in tried.values())
    flights = sum(g["runs"] + g.get("failed", 0) + g.get("incomplete", 0)
                  for g in tried.values())
    rms = [(sc, [x for x in g["tracking_rms_m"] if x is not None]) for sc, g in robust.items()]
    out.append(_claim("R1", "stable control", "every trajectory tracked (Figs. 10, 14, 18, 26)",
                      f"{done} of {flights} Robust EPC flights completed; tracking RMS "
                      + (", ".join(f"{sc} {_fmt(np.mean(x) if x else None, '.2f')} m"
                                   for sc, x in rms) or "n/a"),
                      None if not flights else done == flights,
                      "every Robust EPC flight completes its mission (daemon ends 'done', stop "
                      "reason mission_complete); failed and incomplete flights count as not "
                      "completed", [f"{sc}/{x}" for sc in tried
                                    for x in _missing(groups, sc, ("robust-epc",))]))
    ln = robust.get("linear_noise")
    epc = _g(groups, "linear_noise", "epc")
    ln_lost = _missing(groups, "linear_noise", ("robust-epc", "epc"))
    rows = [
        ("R2", "real-time computation", "query 1.089 ± 1.463 ms on the ODROID (Table 1); EPC "
         "0.13 vs Robust EPC 0.18 ms (ground robot sim)", _r2(ln, epc),
         "Robust EPC's mean query (hits) below the paper's 1.089 ms and the cycle p99 (median "
         "over flights) below the 10 ms period"),
        ("R3", "experience reuse", "controllers learned and reused; intermediate controller "
         "unused past lap 3 (Fig. 11); Robust EPC 17 entries vs EPC 4 (Fig. 4)", _r3(ln, epc),
         "hit rate >= 0.95, >= 2 controllers reused, Robust EPC's database larger than EPC's"),
    ]
    out += [_claim(i, t, p, meas, ok, c, ln_lost) for i, t, p, (meas, ok), c in rows]
    for id_, title, paper, parts in (
            ("R4", "robust constraint satisfaction (time-varying uncertainty)",
             "Figs. 12, 29-30", ("A1", "A5", "A6")),
            ("R5", "better tracking than conservative bounds", "Fig. 14, Table 2",
             ("A2", "A4"))):
        outcomes = [acc[a]["outcome"] for a in parts]
        out.append(_claim(id_, title, paper, "; ".join(f"{a}: {o}" for a, o in
                                                       zip(parts, outcomes)), None,
                          " and ".join(parts)) | {"outcome": _combine(*outcomes)})
    ag = robust.get("aggressive_linear")
    fan = robust.get("fan_wind_circle")
    parts, oks = [], []
    for name, g in (("aggressive_linear", ag), ("fan_wind_circle", fan)):
        if g:
            parts.append(f"{name}: violation events per flight {g['violations']}, max "
                         f"{max(g['max_violation']):.3f} m/s")
            oks.append(max(g["violations"]) <= 1 and max(g["max_violation"]) <=
                       MAX_VIOLATION_M_S)
    out.append(_claim("R6", "constraints held in aggressive flight and strong wind",
                      "3.6 m/s: one 0.03 m/s violation (Fig. 16); fan field: one 0.09 m/s "
                      "(Fig. 19)", "; ".join(parts) or "missing flights",
                      all(oks) if oks else None,
                      f"Robust EPC: <= 1 violation event per flight, max <= "
                      f"{MAX_VIOLATION_M_S} m/s, in both scenarios",
                      [f"{sc}/{x}" for sc in ("aggressive_linear", "fan_wind_circle")
                       for x in _missing(groups, sc, ("robust-epc",))]))
    return out
