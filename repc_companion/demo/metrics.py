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
