"""Flight metrics from the plant's truth and the daemon's control log (never from the
controller's own estimate): constraint violations, tracking error, per-lap controller use."""

from __future__ import annotations

import numpy as np

#: Controller statuses that mean "the intermediate (soft, short-horizon) controller flew".
INTERMEDIATE = frozenset({"intermediate", "recovery", "tightened_empty"})


def violation_runs(t_s: np.ndarray, vel: np.ndarray, vmax: np.ndarray):
    """Violations of the per-axis box |v_i| <= vmax_i.

    Returns (events, steps, max_excess): contiguous runs of violating samples, the number of
    violating samples, and the largest excess (m/s; 0 if none). ``vel`` (K, 3), ``vmax`` (3,).
    """
    if vel.size == 0:
        return 0, 0, 0.0
    excess = np.max(np.abs(vel) - vmax[None, :], axis=1)
    bad = excess > 0
    steps = int(bad.sum())
    events = int(np.sum(bad[1:] & ~bad[:-1]) + (1 if bad[0] else 0))
    return events, steps, float(max(0.0, excess.max()))


def nearest(t_query: np.ndarray, t_ref: np.ndarray) -> np.ndarray:
    """Index of the ``t_ref`` sample nearest to each of ``t_query`` (both sorted)."""
    i = np.clip(np.searchsorted(t_ref, t_query), 1, len(t_ref) - 1)
    left = t_ref[i - 1]
    right = t_ref[i]
    return np.where(np.abs(t_query - left) <= np.abs(right - t_query), i - 1, i)


def flight_metrics(truth: list[dict], control: list[dict], vmax_m_s) -> dict:
    """Metrics over the controlled part of the flight (the span of the control messages)."""
    vmax = np.asarray(vmax_m_s, dtype=float)
    if not truth or not control:
        return {"violations": 0, "violating_steps": 0, "max_violation": 0.0,
                "tracking_rms_m": None, "controlled_s": 0.0, "intermediate_steps_per_lap": []}
    tt = np.array([m["t_s"] for m in truth])
    tc = np.array([m["t_s"] for m in control])
    span = (tt >= tc[0]) & (tt <= tc[-1])
    vel = np.array([m["vel_ned_m_s"] for m in truth])[span]
    events, steps, mx = violation_runs(tt[span], vel, vmax)
    pos_t = np.array([m["pos_ned_m"] for m in truth])
    ref = np.array([m["setpoint_pos_ned_m"] if m.get("setpoint_pos_ned_m") is not None
                    else [np.nan] * 3 for m in control], dtype=float)
    j = nearest(tc, tt)
    err = np.linalg.norm(pos_t[j] - ref, axis=1)
    laps = [int(m.get("lap", 0) or 0) for m in control]
    miss = [m.get("status") in INTERMEDIATE for m in control]
    n_laps = max(laps) + 1 if laps else 0
    per_lap = [int(sum(1 for lap, mi in zip(laps, miss) if lap == k and mi))
               for k in range(n_laps)]
    return {"violations": events, "violating_steps": steps, "max_violation": round(mx, 4),
            "tracking_rms_m": round(float(np.sqrt(np.nanmean(err ** 2))), 4),
            "controlled_s": round(float(tc[-1] - tc[0]), 2),
            "intermediate_steps_per_lap": per_lap}


#: The daemon's control-channel ``mode`` while it flies the mission (its supervisor state).
MISSION_MODE = "mission"


def mission_laps(control: list[dict]) -> list[dict]:
    """The control messages with ``lap`` = -1 wherever the daemon is not flying the mission.

    The daemon keeps the last lap's index after the mission, while it hands the vehicle back
    (``mode`` "landing"; the autopilot is already descending in AUTO.LAND). Counted in the
    last lap, that descent added ~0.3 m of vertical error to lap 3's statistics. Per-lap
    figures are mission figures; violations still count over the whole controlled span.
    """
    return [m if m.get("mode", MISSION_MODE) == MISSION_MODE or m.get("lap", -1) < 0
            else {**m, "lap": -1} for m in control]


# --- Campaign metrics (``repc-companion evaluate``); the demo's keys above stay as they are. ---

#: The six half-planes of the velocity box, in the order of :func:`constraint_row_steps`.
VELOCITY_ROWS = ("+v_north", "-v_north", "+v_east", "-v_east", "+v_down", "-v_down")


def constraint_row_steps(vel: np.ndarray, vmax: np.ndarray) -> list[int]:
    """Violating samples of each half-plane row of |v_i| <= vmax_i (order: VELOCITY_ROWS)."""
    out = []
    for i in range(3):
        out += [int(np.sum(vel[:, i] > vmax[i])), int(np.sum(vel[:, i] < -vmax[i]))]
    return out


def cross_track(pos: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Signed cross-track error (K, 3): ``pos`` minus its nearest point on the polyline ``path``
    (P, 3), both in m, NED. The path need not be uniformly sampled; repeats are ignored."""
    keep = np.r_[True, np.any(np.abs(np.diff(path, axis=0)) > 1e-9, axis=1)]
    path = path[keep]
    if len(path) < 2:
        return pos - path[:1]
    a, seg = path[:-1], np.diff(path, axis=0)
    seg_sq = np.einsum("ij,ij->i", seg, seg)
    from scipy.spatial import cKDTree

    _, iv = cKDTree(path).query(pos)
    best = np.full(pos.shape, np.inf)
    best_d = np.full(len(pos), np.inf)
    for j in (iv - 1, iv):                      # the two segments around the nearest vertex
        j = np.clip(j, 0, len(seg) - 1)
        t = np.clip(np.einsum("ij,ij->i", pos - a[j], seg[j]) / seg_sq[j], 0.0, 1.0)
        e = pos - (a[j] + t[:, None] * seg[j])
        d = np.einsum("ij,ij->i", e, e)
        better = d < best_d
        best[better], best_d[better] = e[better], d[better]
    return best


def timing_stats(values) -> dict:
    """{"n", "mean", "std", "p50", "p99", "max"} of a sample of times (us); None when empty."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    if x.size == 0:
        return {"n": 0, "mean": None, "std": None, "p50": None, "p99": None, "max": None}
    return {"n": int(x.size), "mean": round(float(x.mean()), 2), "std": round(float(x.std()), 2),
            "p50": round(float(np.percentile(x, 50)), 2),
            "p99": round(float(np.percentile(x, 99)), 2), "max": round(float(x.max()), 2)}


def _mean_std(e: np.ndarray) -> tuple[list, list]:
    if len(e) == 0:
        return [None] * 3, [None] * 3
    return ([round(float(v), 4) for v in e.mean(axis=0)],
            [round(float(v), 4) for v in e.std(axis=0)])


def flight_details(truth: list[dict], control: list[dict], vmax_m_s,
                   with_series: bool = False) -> dict:
    """Per-constraint, per-lap and compute-time metrics of one flight, from the plant's truth
    (positions, velocities) and the daemon's control log (reference, lap, controller, times).

    Violations per half-plane row are counted over the controlled span (the same samples as
    :func:`flight_metrics`); per-lap figures over the mission laps (``lap >= 0``).
    Cross-track error is the true position minus its nearest point on the reference path.
    ``with_series`` adds "series": the per-sample truth (controlled span) and control channels
    behind these numbers, rounded (for figures).
    """
    vmax = np.asarray(vmax_m_s, dtype=float)
    empty = {"steps": 0, "rows": list(VELOCITY_ROWS), "row_violating_steps": [0] * 6,
             "laps": [], "controllers_used": 0, "query_us": {}, "cycle_us": {}}
    if not truth or not control:
        return empty
    tt = np.array([m["t_s"] for m in truth])
    tc = np.array([m["t_s"] for m in control])
    span = (tt >= tc[0]) & (tt <= tc[-1])
    vel = np.array([m["vel_ned_m_s"] for m in truth])
    pos = np.array([m["pos_ned_m"] for m in truth])
    laps_c = np.array([int(m.get("lap", 0) if m.get("lap") is not None else 0) for m in control])
    ref = np.array([m["setpoint_pos_ned_m"] if m.get("setpoint_pos_ned_m") is not None
                    else [np.nan] * 3 for m in control], dtype=float)
    status = [m.get("status") for m in control]
    index = np.array([int(m.get("controller_index", -1)) for m in control])
    # tracking error at the control samples
    err_c = pos[nearest(tc, tt)] - ref
    # cross-track error at the truth samples of the mission laps
    mission_c = (laps_c >= 0) & np.all(np.isfinite(ref), axis=1)
    laps_t = laps_c[nearest(tt, tc)]
    in_mission = span & (laps_t >= 0)
    xt = np.full(pos.shape, np.nan)
    if mission_c.sum() >= 2 and in_mission.any():
        xt[in_mission] = cross_track(pos[in_mission], ref[mission_c])
    laps = []
    for k in range(int(laps_c.max()) + 1 if len(laps_c) else 0):
        sel_c = laps_c == k
        sel_t = in_mission & (laps_t == k)
        e = err_c[sel_c]
        e = e[np.all(np.isfinite(e), axis=1)]
        en = np.linalg.norm(e, axis=1)
        xm, xs = _mean_std(xt[sel_t])
        xn = np.linalg.norm(xt[sel_t], axis=1)
        used: dict[str, int] = {}
        for i, st in zip(index[sel_c], np.asarray(status, dtype=object)[sel_c]):
            key = "-1" if st in INTERMEDIATE else str(int(i))
            used[key] = used.get(key, 0) + 1
        _, vsteps, vmx = violation_runs(tt[sel_t], vel[sel_t], vmax)
        laps.append({
            "lap": k, "steps": int(sel_c.sum()),
            "tracking_rms_m": round(float(np.sqrt(np.mean(en ** 2))), 4) if len(en) else None,
            "tracking_abs_mean_m": [round(float(v), 4) for v in np.abs(e).mean(axis=0)]
            if len(e) else [None] * 3,
            "tracking_abs_max_m": [round(float(v), 4) for v in np.abs(e).max(axis=0)]
            if len(e) else [None] * 3,
            "cross_track_mean_m": xm, "cross_track_std_m": xs,
            "cross_track_rms_m": round(float(np.sqrt(np.mean(xn ** 2))), 4) if len(xn) else None,
            "intermediate_steps": used.get("-1", 0), "controller_steps": used,
            "violating_steps": vsteps, "max_violation": round(vmx, 4)})
    hit = np.array([bool(m.get("hit")) for m in control])
    inter = np.array([s in INTERMEDIATE for s in status])
    q = np.array([float(m.get("query_us") or 0.0) for m in control])
    cyc = np.array([float(m.get("cycle_us") or 0.0) for m in control])
    ok_e = err_c[np.all(np.isfinite(err_c), axis=1) & (laps_c >= 0)]
    out = {"steps": int(span.sum()), "rows": list(VELOCITY_ROWS),
            "row_violating_steps": constraint_row_steps(vel[span], vmax),
            "laps": laps, "status_steps": {str(k): int(v) for k, v in
                                           zip(*np.unique(np.asarray(status, dtype=str),
                                                          return_counts=True))},
            "controllers_used": len(set(index[index >= 0].tolist())),
            "tracking_abs_mean_m": [round(float(v), 4) for v in np.abs(ok_e).mean(axis=0)]
            if len(ok_e) else [None] * 3,
            "tracking_abs_max_m": [round(float(v), 4) for v in np.abs(ok_e).max(axis=0)]
            if len(ok_e) else [None] * 3,
            "query_us": {"all": timing_stats(q), "hit": timing_stats(q[hit]),
                         "intermediate": timing_stats(q[inter])},
            "cycle_us": {"all": timing_stats(cyc), "hit": timing_stats(cyc[hit]),
                         "intermediate": timing_stats(cyc[inter])}}
    if with_series:
        out["series"] = {
            "t_s": rounded_list(tt[span], 3), "vel_ned_m_s": rounded_list(vel[span], 3),
            "pos_ned_m": rounded_list(pos[span], 3), "cross_track_m": rounded_list(xt[span], 4),
            "lap": laps_t[span].tolist(), "control_t_s": rounded_list(tc, 3),
            "setpoint_pos_ned_m": rounded_list(ref, 3),
            "controller_index": [-1 if st in INTERMEDIATE else int(i)
                                 for i, st in zip(index, status)]}
    return out


def rounded_list(a, digits: int) -> list:
    """Rounded nested lists with NaN -> None (strict JSON)."""
    a = np.round(np.asarray(a, dtype=float), digits)
    if a.ndim == 1:
        return [None if v != v else v for v in a.tolist()]
    return [[None if v != v else v for v in row] for row in a.tolist()]
