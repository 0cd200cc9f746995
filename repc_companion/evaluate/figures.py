"""PNG figures of the campaign (matplotlib, Agg backend), one per comparison of the paper."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DPI = 80
PLOT_HINT = "pip install 'repc-companion[plot]'"


def require_matplotlib() -> None:
    """Fail early, in one line, when the figures cannot be drawn."""
    from repc_companion.cli import UserError

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UserError(f"the figures need matplotlib: {PLOT_HINT} (or pass "
                        "--no-figures)") from None


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _find(records, scenario, variant, limit=None):
    """The "ok" flights of a group that have samples to draw (not one without control)."""
    out = [r for r in records if r["scenario"] == scenario and r["variant"]["name"] == variant
           and r["status"] == "ok" and (r.get("series") or {}).get("t_s")
           and r["series"].get("control_t_s")]
    return out[:limit] if limit else out


def _arr(x):
    return np.asarray(x, dtype=float)


def _save(fig, out: Path, name: str, written: list) -> None:
    path = out / f"{name}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    written.append(path)


def _velocity_panels(records, panels, axis, out, name, title, written, limit=5):
    """One panel per (scenario, variant, label): velocity component ``axis`` of each seed."""
    panels = [(s, v, lab, _find(records, s, v, limit)) for s, v, lab in panels]
    panels = [p for p in panels if p[3]]
    if not panels:
        return
    plt = _plt()
    fig, axs = plt.subplots(len(panels), 1, figsize=(8, 1.9 * len(panels) + 0.6), sharex=False,
                            squeeze=False)
    for ax, (_s, _v, lab, recs) in zip(axs[:, 0], panels):
        vmax = recs[0]["vel_max_m_s"][axis]
        for r in recs:
            ser = r["series"]
            t = _arr(ser["t_s"])
            ax.plot(t - t[0], _arr(ser["vel_ned_m_s"])[:, axis], lw=0.7)
        ax.axhline(vmax, ls="--", c="k", lw=0.8)
        ax.axhline(-vmax, ls="--", c="k", lw=0.8)
        steps = sum(r["summary"]["violating_steps"] for r in recs)
        ax.set_title(f"{lab}: {len(recs)} seeds, {steps} violating steps", fontsize=9)
        ax.set_ylabel("v (m/s)")
    axs[-1, 0].set_xlabel("time since take-off command (s)")
    fig.suptitle(title, fontsize=10)
    _save(fig, out, name, written)


def fig_controller_index(records, out, written):
    recs = [(v, _find(records, "linear_noise", v, 1)) for v in ("epc", "robust-epc")]
    recs = [(v, r[0]) for v, r in recs if r]
    if not recs:
        return
    plt = _plt()
    fig, axs = plt.subplots(len(recs), 1, figsize=(8, 2.2 * len(recs)), squeeze=False)
    for ax, (v, r) in zip(axs[:, 0], recs):
        t = _arr(r["series"]["control_t_s"])
        ax.plot(t - t[0], r["series"]["controller_index"], ".", ms=1.5)
        ax.set_title(f"linear_noise, {v}, seed {r['seed']}: {r['details']['controllers_used']} "
                     "controllers (-1 = intermediate)", fontsize=9)
        ax.set_ylabel("controller index")
    axs[-1, 0].set_xlabel("time (s)")
    _save(fig, out, "fig04_controller_index", written)


def fig_controller_time_per_lap(records, out, written):
    rec = _find(records, "linear_noise", "robust-epc", 1)
    if not rec:
        return
    laps = rec[0]["details"]["laps"]
    totals: dict = {}
    for lap in laps:
        for k, v in lap["controller_steps"].items():
            totals[k] = totals.get(k, 0) + v
    top = [k for k, _ in sorted(totals.items(), key=lambda kv: -kv[1]) if k != "-1"][:8]
    keys = ["-1", *top, "other"]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.4))
    bottom = np.zeros(len(laps))
    for k in keys:
        vals = np.array([sum(v for kk, v in lap["controller_steps"].items()
                             if (kk == k) or (k == "other" and kk not in top and kk != "-1"))
                         for lap in laps]) * 0.01
        ax.bar(np.arange(1, len(laps) + 1), vals, bottom=bottom,
               label="intermediate" if k == "-1" else (k if k == "other" else f"#{k}"))
        bottom += vals
    ax.set_xlabel("lap")
    ax.set_ylabel("time (s)")
    ax.set_title("linear_noise, Robust EPC: time per controller per lap", fontsize=9)
    ax.legend(fontsize=7, ncol=5)
    _save(fig, out, "fig11_controller_time_per_lap", written)


def fig_fixed_bound(records, groups, out, written):
    sc = "vertical_circle_noise_low"
    fixed = {r["variant"]["name"] for r in records if r["scenario"] == sc
             and r["variant"]["name"].startswith("fixed-bound")}
    variants = ["robust-epc", *sorted(fixed, reverse=True)]
    recs = [(v, _find(records, sc, v, 1)) for v in variants]
    recs = [(v, r[0]) for v, r in recs if r]
    if not recs:
        return
    plt = _plt()
    fig, axs = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ref = recs[0][1]["series"]
    tc = _arr(ref["control_t_s"])
    sp = _arr(ref["setpoint_pos_ned_m"])
    for ax, i, lab in ((axs[0], 1, "y (m)"), (axs[1], 2, "altitude (m)")):
        sign = -1 if i == 2 else 1
        ax.plot(tc, sign * sp[:, i], "k--", lw=1, label="reference")
        for v, r in recs:
            t = _arr(r["series"]["t_s"])
            dv = r.get("fixed_delta_x")
            lbl = v if dv is None else f"{v} ({dv[3]:.3f} m/s)"
            ax.plot(t, sign * _arr(r["series"]["pos_ned_m"])[:, i], lw=0.9, label=lbl)
        ax.set_ylabel(lab)
    axs[0].legend(fontsize=7)
    axs[1].set_xlabel("time (s)")
    axs[0].set_title(f"{sc}: belief propagation vs fixed bounds", fontsize=9)
    _save(fig, out, "fig14_fixed_bound", written)


def _smooth(t, x, window_s=2.0):
    """Exponential smoothing (time constant ``window_s``), NaN kept out."""
    y = np.empty_like(x)
    acc = np.nan
    for k in range(len(x)):
        a = 1.0 if k == 0 else min(1.0, (t[k] - t[k - 1]) / window_s)
        acc = x[k] if not np.isfinite(acc) else (acc if not np.isfinite(x[k])
                                                   else acc + a * (x[k] - acc))
        y[k] = acc
    return y


def fig_cross_track(records, out, written):
    sc = "crosswind_linear"
    variants = ("reactive", "epc-observer", "epc-lwpr", "epc-issgpr")
    recs = [(v, _find(records, sc, v)) for v in variants]
    recs = [(v, r) for v, r in recs if r]
    if not recs:
        return
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.4))
    for v, rs in recs:
        for j, r in enumerate(rs):
            t = _arr(r["series"]["t_s"])
            x = _arr(r["series"]["cross_track_m"])[:, 0]
            ax.plot(t, _smooth(t, x), lw=0.9, label=v if j == 0 else None,
                    color=f"C{variants.index(v)}")
    ax.axhline(0, c="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("north cross-track (m)")
    ax.set_title(f"{sc}: cross-track error along the wind, exponentially smoothed (2 s)",
                 fontsize=9)
    ax.legend(fontsize=7)
    _save(fig, out, "fig08_crosstrack_adaptation", written)


def fig_bounds_vo(records, out, written):
    rec = _find(records, "hexarotor_vo", "robust-epc", 1)
    if not rec or not rec[0]["series"]["tube"].get("t_s"):
        return
    ser, tube = rec[0]["series"], rec[0]["series"]["tube"]
    t, tq = _arr(ser["t_s"]), _arr(tube["t_s"])
    d = _arr(tube["dvel_stage1"])
    v, p = _arr(ser["vel_ned_m_s"]), _arr(ser["pos_ned_m"])
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(8, 5.5), sharex=True)
    axs[0].plot(tq, d[:, 0], label="north")
    axs[0].plot(tq, d[:, 2], label="down")
    axs[0].set_ylabel("bound δv (m/s)")
    axs[0].legend(fontsize=7)
    axs[1].plot(t, np.abs(v[:, 0]), label="|v north|")
    axs[1].plot(t, np.abs(v[:, 2]), label="|v down|")
    axs[1].set_ylabel("speed (m/s)")
    axs[1].legend(fontsize=7)
    axs[2].plot(t, -p[:, 2])
    axs[2].set_ylabel("altitude (m)")
    axs[2].set_xlabel("time (s)")
    axs[0].set_title("hexarotor_vo, Robust EPC: stage-1 velocity bound vs speed and altitude",
                     fontsize=9)
    _save(fig, out, "fig28_bounds_vo", written)


def fig_frequency(groups, out, written):
    items = []
    for (sc, var), g in sorted(groups.items()):
        if not g["runs"] or not g["rows"]:
            continue
        r = max(g["rows"], key=lambda r: r["freq"] or 0)
        items.append((f"{sc}\n{var} ({r['row']})", r))
    if not items:
        return
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 0.32 * len(items) + 1.4))
    floor = 1e-6
    for y, (_lab, r) in enumerate(items):
        f = max(r["freq"] or 0, floor)
        ax.plot([max(r["cp_low"], floor), max(r["cp_high"], floor)], [y, y], c="C0")
        ax.plot(f, y, "o", c="C3" if r["alpha"] is not None and not r["consistent"] else "C0",
                ms=4)
        if r["alpha"] is not None:
            ax.plot(r["alpha"], y, "|", c="k", ms=10)
    ax.set_yticks(range(len(items)), [lab for lab, _ in items], fontsize=6)
    ax.set_xscale("log")
    ax.set_xlim(floor * 0.5, 1)
    ax.set_xlabel("per-step violation frequency of the worst row (95% Clopper-Pearson); "
                  "| = alpha; 1e-6 = none")
    ax.invert_yaxis()
    _save(fig, out, "violation_frequency", written)


def write_figures(records: list[dict], groups: dict, out: Path) -> list[Path]:
    """Every figure whose flights are in ``records``; returns the files written."""
    out = Path(out)
    written: list[Path] = []
    _velocity_panels(records, [("linear_noise", v, lab) for v, lab in (
        ("reactive", "L1 reactive"), ("epc", "EPC (N = 25)"), ("rmpc", "R-MPC (QP, N = 10)"),
        ("robust-epc", "Robust EPC (N = 25)"))], 1, out, "fig12_velocity_linear_noise",
        "linear_noise: east (y) velocity, 5 seeds per controller", written)
    _velocity_panels(records, [("linear_noise", v, lab) for v, lab in (
        ("epc-observer", "EPC + observer"), ("epc", "EPC + LWPR"),
        ("epc-issgpr", "EPC + ISSGPR"))], 1, out, "fig09_violations_adaptation",
        "linear_noise: EPC with each adaptation strategy", written)
    _velocity_panels(records, [("hexarotor_vo", "epc", "EPC"),
                               ("hexarotor_vo", "robust-epc", "Robust EPC")], 0, out,
                     "fig29_30_hexarotor_velocity", "hexarotor_vo: north velocity", written)
    _velocity_panels(records, [("aggressive_linear", "robust-epc", "aggressive_linear, east"),
                               ("fan_wind_circle", "robust-epc", "fan_wind_circle, north")],
                     1, out, "fig16_19_aggressive", "Robust EPC in aggressive flight", written)
    fig_controller_index(records, out, written)
    fig_controller_time_per_lap(records, out, written)
    fig_fixed_bound(records, groups, out, written)
    fig_cross_track(records, out, written)
    fig_bounds_vo(records, out, written)
    fig_frequency(groups, out, written)
    return written
