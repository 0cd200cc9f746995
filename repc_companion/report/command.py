"""`repc-companion report LOG --out DIR`: one flight's plots (PNG) and summary.md (plus
metrics.json) from a merged MCAP flight log (``repc-companion demo --log PATH``) or a
daemon's own log (no truth channel: metrics from the estimate)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

#: PNG name -> the plots function drawing it (per-lap takes the metrics' list).
PLOTS = ("tracking.png", "velocity_limits.png", "controller_index.png", "timing.png",
         "database.png", "intermediate_per_lap.png", "events.png")


def add_arguments(p) -> None:
    p.add_argument("log", help="MCAP flight log (repc-companion demo --log, or the daemon's log)")
    p.add_argument("--out", required=True, help="output directory (created)")
    p.add_argument("--vel-max-m-s", default=None, metavar="VN,VE,VD",
                   help="velocity limits (m/s) when the log does not carry its settings")


def _vel_max(text: str | None):
    from repc_companion.cli import UserError

    if text is None:
        return None
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) and x > 0 for x in v):
        raise UserError(f"--vel-max-m-s {text!r}: expected three positive numbers VN,VE,VD")
    return v


def make_report(log, out, vel_max_m_s=None) -> dict:
    """Write the report of ``log`` into ``out``; returns {"metrics", "plots", "summary"}.
    Raises ``flightlog.LogError`` for an unusable log, ImportError without matplotlib."""
    from . import plots as P
    from .flightlog import load_flight
    from .summary import process_noise, report_laps, report_metrics, write_summary

    P.pyplot()                                  # fail before anything is written
    fl = load_flight(log, vel_max_m_s)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = report_metrics(fl)
    laps = report_laps(fl)
    draw = {"tracking.png": P.plot_tracking, "velocity_limits.png": P.plot_velocity_limits,
            "controller_index.png": P.plot_controller_index, "timing.png": P.plot_timing,
            "database.png": P.plot_database, "events.png": P.plot_events,
            "intermediate_per_lap.png":
                lambda f, path: P.plot_per_lap(metrics["intermediate_steps_per_lap"], path)}
    for name in PLOTS:
        draw[name](fl, out / name)
    pn = process_noise(fl)
    write_summary(fl, metrics, list(PLOTS), out / "summary.md", laps, pn)
    doc = {"log": str(log), "metrics_source": "truth" if fl.has_truth else "estimate",
           "vel_max_m_s": None if fl.vel_max_m_s is None else [float(x) for x in
                                                                fl.vel_max_m_s],
           "metrics": metrics, "laps": laps, "daemon": fl.summary_event,
           "unfinished": fl.unfinished or None,
           "process_noise": {k: v for k, v in pn.items() if k != "lines"}}
    (out / "metrics.json").write_text(json.dumps(doc, indent=1))
    return {"metrics": metrics, "plots": [str(out / n) for n in PLOTS],
            "summary": str(out / "summary.md"), "unfinished": fl.unfinished}


def run(args) -> int:
    from repc_companion.cli import UserError

    from .flightlog import LogError

    vmax = _vel_max(args.vel_max_m_s)
    try:
        res = make_report(args.log, args.out, vmax)
    except LogError as exc:
        raise UserError(str(exc)) from None
    except ImportError as exc:
        if "matplotlib" not in str(exc):
            raise
        raise UserError("matplotlib is needed for the plots: pip install "
                        "'repc-companion[plot]'") from None
    except OSError as exc:
        raise UserError(f"--out {args.out!r}: {exc.strerror or exc}") from None
    if res["unfinished"]:
        print(f"warning: {res['unfinished']}", file=sys.stderr)
    print(f"report written to {res['summary']} ({len(res['plots'])} plots)", file=sys.stdout)
    return 0
