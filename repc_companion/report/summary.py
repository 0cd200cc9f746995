"""summary.md of one flight: the demo metrics (``demo.metrics.flight_metrics``, from the
plant's truth when the log has it, from the daemon's estimate otherwise), the per-lap figures
of the mission (``demo.metrics.flight_details``, the campaign's), the daemon's own statistics
(its closing ``summary`` event) and the list of events."""

from __future__ import annotations

import json

import numpy as np

from repc_companion.demo.metrics import flight_details, flight_metrics, mission_laps

_VIOLATION_KEYS = ("violations", "violating_steps", "max_violation")


def _source_and_limits(fl):
    """The samples the metrics come from (the truth, else the estimate) and the velocity
    limits (3,) (unbounded when unknown: the violation figures are then reported as None)."""
    source = fl.truth if fl.has_truth else fl.state
    vmax = fl.vel_max_m_s if fl.vel_max_m_s is not None else np.full(3, np.inf)
    return source, vmax


def report_metrics(fl) -> dict:
    """``flight_metrics`` over the truth (or the estimate), plus where they came from.

    Without known limits the violation metrics are None (not zero)."""
    source, vmax = _source_and_limits(fl)
    m = flight_metrics(source, fl.control, vmax)
    if fl.vel_max_m_s is None:
        m.update(dict.fromkeys(_VIOLATION_KEYS))
    return m


def report_laps(fl) -> list[dict]:
    """Per mission lap (the hand-back left out, as in the campaign): tracking and cross-track
    error, intermediate-controller steps and violations (None without known limits), from the
    same source as :func:`report_metrics`. [] when the mission has no laps (hover) or was
    not flown."""
    source, vmax = _source_and_limits(fl)
    known = fl.vel_max_m_s is not None
    laps = flight_details(source, mission_laps(fl.control), vmax)["laps"]
    keep = ("lap", "steps", "tracking_rms_m", "cross_track_rms_m", "cross_track_mean_m",
            "intermediate_steps", "violating_steps", "max_violation")
    out = []
    for lap in laps:
        row = {k: lap[k] for k in keep}
        if not known:
            row["violating_steps"] = row["max_violation"] = None
        out.append(row)
    return out


_LAP_HEADER = ("| lap | control steps | tracking RMS (m) | cross-track RMS (m) | "
               "cross-track mean N / E / D (m) | intermediate steps | violating steps | "
               "max violation (m/s) |")


def lap_table(laps: list[dict]) -> list[str]:
    """The per-lap rows of summary.md (``report_laps``' list); a line saying so when empty."""
    if not laps:
        return ["No laps: the mission has none (hover) or was not flown."]
    lines = [_LAP_HEADER, "|---|---|---|---|---|---|---|---|"]
    for r in laps:
        mean = r["cross_track_mean_m"]
        mean_s = ("n/a" if mean is None or any(v is None for v in mean)
                  else " / ".join(f"{v:+.3f}" for v in mean))
        lines.append(f"| {r['lap'] + 1} | {r['steps']} | {_cell(r['tracking_rms_m'])} | "
                     f"{_cell(r['cross_track_rms_m'])} | {mean_s} | "
                     f"{r['intermediate_steps']} | {_cell(r['violating_steps'])} | "
                     f"{_cell(r['max_violation'])} |")
    return lines


def _cell(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def _esc(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def process_noise(fl) -> dict:
    """The flight's process-noise measurement (``fit-process-noise``) as plain data: steps,
    measured and modelled velocity error std per axis, the levels the flight had and needed,
    the suggestion, and the text lines; or ``{"skipped": reason}`` (no settings in the log,
    too short)."""
    from repc_companion.adaptation.fit_command import flight_settings, transitions_of
    from repc_companion.adaptation.process_noise_command import (
        measure_transitions,
        report_lines,
        suggestion,
    )
    from repc_companion.cli import UserError

    try:
        settings = flight_settings(fl, None)
        level, fit = measure_transitions(settings, transitions_of(fl, settings), fl.path)
    except UserError as exc:
        return {"skipped": str(exc)}
    return {"steps": list(fit.steps), "measured_m_s": fit.measured_m_s.round(5).tolist(),
            "model_m_s": fit.model_m_s.round(5).tolist(),
            "level_m_s2": level.tolist(), "level_needed_m_s2": fit.level_m_s2.round(4).tolist(),
            "suggested_m_s2": suggestion(fit), "lines": report_lines(fit, level)}


def _process_noise_lines(pn: dict | None) -> list[str]:
    if pn is None:
        return []
    head = ["", "## Process noise W: the model's error k steps ahead", ""]
    if "skipped" in pn:
        return [*head, f"Not measured: {_esc(pn['skipped'])} (`repc-companion "
                       "fit-process-noise LOG --config FILE` takes the settings)."]
    return [*head, "The corrected model's velocity error with the applied inputs (the "
                   "flight's adaptation replayed) against the tube's open loop under W "
                   "(`repc-companion fit-process-noise`):", "", "```", *pn["lines"],
                   f"suggested: controller.process_noise_accel_m_s2: {pn['suggested_m_s2']}",
                   "```"]


def write_summary(fl, metrics: dict, plots: list[str], path, laps: list[dict] = (),
                  process_noise: dict | None = None) -> str:
    """Write summary.md; returns its text. ``laps``: :func:`report_laps`' list;
    ``process_noise``: :func:`process_noise`' dict (None: no section)."""
    cfg = fl.config or {}
    lines = [f"# Flight report: {fl.path}", ""]
    if fl.unfinished:
        lines += [f"**The log is incomplete:** {_esc(fl.unfinished)}. The report covers what "
                  "could be read; the daemon's closing summary may be missing.", ""]
    lines.append(f"- vehicle: {fl.vehicle_id}" + (f" (truth channel `{fl.truth_topic}`)"
                                                  if fl.truth_topic else ""))
    if cfg:
        lines.append(f"- controller: {cfg.get('controller', {}).get('mode', '?')}, mission: "
                     f"{cfg.get('mission', {}).get('type', '?')}")
    vmax = (f"{[float(x) for x in fl.vel_max_m_s]} m/s (from {fl.vel_max_source})"
            if fl.vel_max_m_s is not None
            else "unknown (not in the log; pass --vel-max-m-s): violation metrics n/a")
    lines.append(f"- velocity limits |v_i| <= {vmax}")
    tc = [m["t_s"] for m in fl.control if m.get("t_s") is not None]
    if tc:
        lines.append(f"- controlled from t = {tc[0]:.2f} s to {tc[-1]:.2f} s "
                     f"({len(fl.control)} control cycles, {len(fl.tube)} tube messages)")
    if fl.has_truth:
        lines.append("- **metrics from the plant's ground truth** (`truth` channel), never "
                     "from the controller's estimate")
    else:
        lines.append("- **metrics from the estimate**: this log has no truth channel (a real "
                     "flight's daemon log), so they are the controller's own view")
    lines += ["", "## Metrics", "", "| metric | value |", "|---|---|"]
    for k, v in metrics.items():
        lines.append(f"| {k} | {_cell(v)} |")
    lines += ["", "## Per lap (mission only: the take-off and the hand-back are left out)",
              "", "Cross-track error: the position minus its nearest point on the reference "
              "path.", "", *lap_table(list(laps))]
    daemon = fl.summary_event
    if daemon:
        lines += ["", "## Daemon statistics (its closing summary event)", "",
                  "| statistic | value |", "|---|---|"]
        for k in ("db_size", "hits", "misses", "added", "derived", "deadline_misses", "state"):
            if k in daemon:
                lines.append(f"| {k} | {_cell(daemon[k])} |")
        for k in ("query_us", "cycle_us"):
            d = daemon.get(k)
            if isinstance(d, dict):
                lines.append(f"| {k} p50 / p99 / max | {_cell(d.get('p50'))} / "
                             f"{_cell(d.get('p99'))} / {_cell(d.get('max'))} |")
    lines += _process_noise_lines(process_noise)
    lines += ["", "## Plots", ""]
    lines += [f"- [{p}]({p})" for p in plots]
    lines += ["", "## Events", "", "| t (s) | source | severity | kind | message |",
              "|---|---|---|---|---|"]
    rows = [(e.get("t_s"), "daemon", e.get("severity", ""), e.get("kind", ""),
             e.get("message", "")) for e in fl.events]
    rows += [(e.get("t_s"), "plant", "", "", e.get("text", "")) for e in fl.plant_events]
    rows.sort(key=lambda r: r[0] if r[0] is not None else -1.0)
    for t, src, sev, kind, msg in rows:
        ts = f"{t:.2f}" if isinstance(t, (int, float)) else "?"
        lines.append(f"| {ts} | {src} | {sev} | {_esc(kind)} | {_esc(msg)} |")
    text = "\n".join(lines) + "\n"
    with open(path, "w") as f:
        f.write(text)
    return text
