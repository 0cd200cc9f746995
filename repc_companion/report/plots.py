"""The report's figures (matplotlib, Agg backend). Each ``plot_*`` takes a :class:`Flight`
and the output path and writes one PNG; nothing here computes a metric that
``repc_companion.demo.metrics`` already computes."""

from __future__ import annotations

import numpy as np

from repc_companion.demo.metrics import INTERMEDIATE, nearest

AXES = ("north", "east", "down")
_SEV_COLOR = {"debug": "0.6", "info": "tab:blue", "warning": "tab:orange", "error": "tab:red",
              "critical": "darkred"}


def pyplot():
    """matplotlib.pyplot on the Agg backend (ImportError if matplotlib is missing)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _arr(msgs, key, width):
    """(K, width) float array of a vector field (missing/None -> NaN)."""
    out = np.full((len(msgs), width), np.nan)
    for i, m in enumerate(msgs):
        v = m.get(key)
        if isinstance(v, list) and len(v) == width:
            out[i] = [np.nan if x is None else x for x in v]
    return out


def _t(msgs) -> np.ndarray:
    return np.array([m.get("t_s") if m.get("t_s") is not None else np.nan for m in msgs],
                    dtype=float)


def tube_stage(fl, stage: str) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, delta_x (K, 6)) of the tube channel: stage "k0" (the current step) or "max" (the
    largest bound over the horizon)."""
    ts, rows = [], []
    for m in fl.tube:
        dx = np.array([[np.nan if x is None else x for x in r] for r in m.get("delta_x") or []],
                      dtype=float)
        if dx.ndim != 2 or dx.shape[1] < 6 or m.get("t_s") is None:
            continue
        ts.append(m["t_s"])
        rows.append(dx[0, :6] if stage == "k0" else np.nanmax(dx[:, :6], axis=0))
    return np.array(ts, dtype=float), np.array(rows, dtype=float).reshape(-1, 6)


def _save(plt, fig, path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_tracking(fl, path) -> None:
    """Position and velocity (estimate, truth if any) against the reference; the velocity
    limits and the tightened limits vmax - delta^x_k from the tube channel."""
    plt = pyplot()
    fig, ax = plt.subplots(2, 3, figsize=(14, 7), sharex=True)
    ts, tc = _t(fl.state), _t(fl.control)
    est = {"pos": _arr(fl.state, "pos_ned_m", 3), "vel": _arr(fl.state, "vel_ned_m_s", 3)}
    ref = {"pos": _arr(fl.control, "setpoint_pos_ned_m", 3),
           "vel": _arr(fl.control, "setpoint_vel_ned_m_s", 3)}
    tt = _t(fl.truth)
    true = {"pos": _arr(fl.truth, "pos_ned_m", 3), "vel": _arr(fl.truth, "vel_ned_m_s", 3)}
    t0, dx0 = tube_stage(fl, "k0")
    tN, dxN = tube_stage(fl, "max")
    for row, (kind, unit) in enumerate((("pos", "m"), ("vel", "m/s"))):
        for i, name in enumerate(AXES):
            a = ax[row, i]
            if fl.has_truth:
                a.plot(tt, true[kind][:, i], color="k", lw=0.8, label="truth")
            a.plot(ts, est[kind][:, i], color="tab:blue", lw=0.8, alpha=0.8, label="estimate")
            a.plot(tc, ref[kind][:, i], color="tab:green", lw=1.0, ls="--", label="reference")
            if kind == "pos" and len(t0) and len(tc) > 1:
                r = ref["pos"][nearest(t0, tc), i]
                a.fill_between(t0, r - dx0[:, i], r + dx0[:, i], step="post", alpha=0.2,
                               color="tab:green", label="reference +- delta_x (k=0)")
            if kind == "vel" and fl.vel_max_m_s is not None:
                vm = fl.vel_max_m_s[i]
                a.axhline(vm, color="tab:red", lw=1.0, label="limit")
                a.axhline(-vm, color="tab:red", lw=1.0)
                for tx, d, ls, lab in ((t0, dx0, "--", "tightened (k=0)"),
                                       (tN, dxN, ":", "tightened (max over k)")):
                    if len(tx):
                        a.step(tx, vm - d[:, 3 + i], where="post", color="tab:orange", ls=ls,
                               lw=0.9, label=lab)
                        a.step(tx, -(vm - d[:, 3 + i]), where="post", color="tab:orange",
                               ls=ls, lw=0.9)
            a.set_title(f"{'position' if kind == 'pos' else 'velocity'} {name}")
            a.set_ylabel(unit)
            a.grid(alpha=0.3)
    for a in ax[1]:
        a.set_xlabel("t (s)")
    ax[1, 0].legend(fontsize=7, loc="best")
    ax[0, 0].legend(fontsize=7, loc="best")
    _save(plt, fig, path)


def plot_velocity_limits(fl, path) -> None:
    """True velocity (the estimate when the log has no truth) against the limits, samples
    outside |v_i| <= vmax_i marked; only the controlled span counts."""
    plt = pyplot()
    src = fl.truth if fl.has_truth else fl.state
    t = _t(src)
    v = _arr(src, "vel_ned_m_s", 3)
    tc = _t(fl.control)
    span = (t >= tc[0]) & (t <= tc[-1]) if len(tc) else np.zeros(len(t), bool)
    fig, ax = plt.subplots(3, 1, figsize=(12, 7), sharex=True)
    for i, name in enumerate(AXES):
        a = ax[i]
        a.plot(t, v[:, i], color="k", lw=0.8, label="true velocity" if fl.has_truth
               else "estimated velocity (no truth channel)")
        if len(tc):
            a.axvspan(tc[0], tc[-1], color="tab:green", alpha=0.06, label="controlled")
        if fl.vel_max_m_s is not None:
            vm = fl.vel_max_m_s[i]
            a.axhline(vm, color="tab:red", lw=1.0, label="limit")
            a.axhline(-vm, color="tab:red", lw=1.0)
            bad = span & (np.abs(v[:, i]) > vm)
            if bad.any():
                a.plot(t[bad], v[bad, i], "x", color="tab:red", ms=5,
                       label=f"violations ({int(bad.sum())} samples)")
        a.set_ylabel(f"v {name} (m/s)")
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    ax[-1].set_xlabel("t (s)")
    ax[0].set_title(("true" if fl.has_truth else "estimated") + " velocity against the limits"
                    + ("" if fl.vel_max_m_s is not None else " (limits unknown)"))
    _save(plt, fig, path)


def plot_controller_index(fl, path) -> None:
    """Database entry used per cycle; -1 = the intermediate controller (paper Fig. 4)."""
    plt = pyplot()
    tc = _t(fl.control)
    idx = np.array([m.get("controller_index", -1) for m in fl.control], dtype=float)
    inter = np.array([m.get("status") in INTERMEDIATE or m.get("controller_index") == -1
                      for m in fl.control], dtype=bool)
    fig, a = plt.subplots(figsize=(12, 4))
    a.plot(tc[~inter], idx[~inter], ".", ms=2, color="tab:blue", label="database entry")
    a.plot(tc[inter], idx[inter], ".", ms=3, color="tab:red", label="intermediate (-1)")
    a.set_xlabel("t (s)")
    a.set_ylabel("controller index")
    a.set_title("active controller over time")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    _save(plt, fig, path)


def plot_timing(fl, path) -> None:
    """Histograms of the database query time and the control-cycle time (us, log bins)."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    for a, key in zip(ax, ("query_us", "cycle_us")):
        x = np.array([m.get(key) for m in fl.control if isinstance(m.get(key), (int, float))],
                     dtype=float)
        x = x[np.isfinite(x) & (x > 0)]
        if x.size:
            bins = np.logspace(np.log10(x.min()), np.log10(x.max()) + 1e-9, 50)
            a.hist(x, bins=bins, color="tab:blue", alpha=0.8)
            a.set_xscale("log")
            for q, ls in ((50, "--"), (99, ":")):
                p = float(np.percentile(x, q))
                a.axvline(p, color="k", ls=ls, label=f"p{q} {p:.0f} us")
            a.legend(fontsize=8)
        a.set_xlabel(f"{key.removesuffix('_us')} time (us)")
        a.set_ylabel("cycles")
        a.set_title(f"{key} ({x.size} cycles)")
    _save(plt, fig, path)


def db_size_series(fl) -> tuple[np.ndarray, np.ndarray, str]:
    """(t_s, size, label): the ``db`` channel's size when the log has it, otherwise the
    number of distinct entries used so far (a lower bound of the size)."""
    if fl.db:
        return _t(fl.db), np.array([m.get("size", 0) for m in fl.db], float), "database size"
    seen: set[int] = set()
    size = []
    for m in fl.control:
        i = m.get("controller_index")
        if isinstance(i, int) and i >= 0:
            seen.add(i)
        size.append(len(seen))
    return _t(fl.control), np.array(size, float), "distinct entries used (no db channel)"


def plot_database(fl, path) -> None:
    """Database size and cumulative hits / misses over time."""
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(12, 6), sharex=True)
    t, size, label = db_size_series(fl)
    ax[0].step(t, size, where="post", color="tab:blue", label=label)
    final = (fl.summary_event or {}).get("db_size")
    if isinstance(final, int) and len(t):
        ax[0].plot([t[-1]], [final], "o", color="tab:red", label=f"final size {final}")
    ax[0].set_ylabel("entries")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    tc = _t(fl.control)
    hit = np.array([bool(m.get("hit")) for m in fl.control], dtype=bool)
    ax[1].plot(tc, np.cumsum(hit), color="tab:green", label="hits")
    ax[1].plot(tc, np.cumsum(~hit), color="tab:red", label="misses")
    ax[1].set_ylabel("cumulative cycles")
    ax[1].set_xlabel("t (s)")
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3)
    ax[0].set_title("experience database")
    _save(plt, fig, path)


def plot_per_lap(per_lap: list[int], path) -> None:
    """Intermediate-controller steps per lap (``flight_metrics``' list; paper Fig. 11)."""
    plt = pyplot()
    fig, a = plt.subplots(figsize=(7, 4))
    if per_lap:
        a.bar(np.arange(1, len(per_lap) + 1), per_lap, color="tab:red")
        a.set_xticks(np.arange(1, len(per_lap) + 1))
    else:
        a.text(0.5, 0.5, "no laps in this mission", ha="center", va="center",
               transform=a.transAxes)
    a.set_xlabel("lap")
    a.set_ylabel("intermediate-controller steps")
    a.set_title("intermediate controller per lap")
    a.grid(alpha=0.3, axis="y")
    _save(plt, fig, path)


def plot_events(fl, path) -> None:
    """Daemon events (by severity) and plant events over time, the supervisor mode shaded."""
    plt = pyplot()
    fig, a = plt.subplots(figsize=(12, 4.5))
    tc = _t(fl.control)
    modes = [m.get("mode", "") for m in fl.control]
    if len(tc):
        start = 0
        palette = plt.get_cmap("tab10")
        names = sorted(set(modes))
        for k in range(1, len(modes) + 1):
            if k == len(modes) or modes[k] != modes[start]:
                c = palette(names.index(modes[start]) % 10)
                a.axvspan(tc[start], tc[min(k, len(tc) - 1)], color=c, alpha=0.12,
                          label=modes[start] if modes[start] not in modes[:start] else None)
                start = k
    rows = {"plant": 0.0}
    for e in fl.events:
        if e.get("t_s") is None:
            continue
        sev = e.get("severity", "info")
        y = 1.0 + list(_SEV_COLOR).index(sev) if sev in _SEV_COLOR else 1.0
        a.plot(e["t_s"], y, "o", color=_SEV_COLOR.get(sev, "k"))
        a.annotate(str(e.get("kind", "")), (e["t_s"], y), fontsize=7, rotation=30,
                   xytext=(2, 4), textcoords="offset points")
    for e in fl.plant_events:
        if e.get("t_s") is None:
            continue
        a.plot(e["t_s"], rows["plant"], "s", color="0.3")
        a.annotate(str(e.get("text", ""))[:40], (e["t_s"], 0.0), fontsize=7, rotation=30,
                   xytext=(2, 4), textcoords="offset points")
    a.set_yticks([0, *[1 + i for i in range(len(_SEV_COLOR))]],
                 ["plant", *[f"daemon {s}" for s in _SEV_COLOR]])
    a.set_ylim(-0.5, len(_SEV_COLOR) + 1)
    a.set_xlabel("t (s)")
    a.set_title("events (shaded: supervisor mode)")
    if len(tc):
        a.legend(fontsize=7, loc="upper left", ncol=4)
    a.grid(alpha=0.3, axis="x")
    _save(plt, fig, path)
