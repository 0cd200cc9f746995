"""DIR/RESULTS.md: the paper's claims and the acceptance checks, then the pooled tables
behind them (one function per section)."""

from __future__ import annotations

import time
from pathlib import Path

from repc_companion.evaluate.files import write_text


def _f(x, digits=3):
    return "-" if x is None else f"{x:.{digits}f}"


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def _cell(value) -> str:
    """A table cell's text: a ``|`` in it (``|y|``) is escaped, or it would split the cell."""
    return str(value).replace("|", "\\|")


def _table(head: list[str], rows: list[list]) -> list[str]:
    out = ["| " + " | ".join(map(_cell, head)) + " |", "|" + "---|" * len(head)]
    return [*out, *("| " + " | ".join(map(_cell, r)) + " |" for r in rows), ""]


def _section(title: str, intro: str, head: list[str], rows: list[list]) -> list[str]:
    return [f"## {title}", "", *([intro, ""] if intro else []), *_table(head, rows)]


def campaign_time(history: list[dict]) -> dict:
    """Wall time summed over the invocations that flew something (resumed campaigns add up),
    an interrupted one included: its time was spent, its finished flights are kept."""
    flown = [h for h in history if h.get("flown") or h.get("interrupted")]
    return {"wall_s": sum(h.get("wall_s", 0.0) for h in flown), "invocations": len(flown),
            "interrupted": sum(bool(h.get("interrupted")) for h in flown),
            "flights": sum(h.get("flown", 0) for h in flown),
            "jobs": sorted({h["jobs"] for h in flown}),
            "load": [h.get("load_avg_start") for h in flown] + [flown[-1].get("load_avg_end")]
            if flown else []}


def _claims(title: str, claims: list[dict]) -> list[str]:
    out = _section(title, "", ["", "claim", "paper", "measured here", "outcome"],
                   [[c["id"], c["title"], c["paper"], c["measured"], f"**{c['outcome']}**"]
                    for c in claims])
    return out + [f"- {c['id']}: {c['criterion']}" for c in claims] + [""]


def _flights(groups: dict) -> list[str]:
    out = ["## Flights per scenario and controller", "",
           "Violating steps: truth samples (100 Hz) outside the nominal velocity box over the "
           "controlled span (take-off to landing), per seed. Tracking RMS: |p_true - p_ref| at "
           "the control samples. Intermediate: intermediate-controller steps per lap (mean "
           "over seeds; R-MPC's online QP counts as intermediate).", ""]
    head = ["variant", "flights", "violating steps (total: per seed)", "events",
            "max violation m/s", "tracking RMS m", "db size", "controllers used",
            "intermediate steps per lap"]
    by_scenario: dict = {}
    for (sc, var), g in groups.items():
        by_scenario.setdefault(sc, []).append((var, g))
    for sc, items in by_scenario.items():
        rows = []
        for var, g in items:
            lost = [f"{k} {g[k]}" for k in ("failed", "incomplete") if g.get(k)]
            fl = f"{g['runs']}" + (f" ({', '.join(lost)})" if lost else "")
            if not g["runs"]:
                rows.append([var, fl] + ["-"] * 7)
                continue
            rows.append([var, fl, f"{sum(g['violating_steps'])}: {g['violating_steps']}",
                         sum(g["violations"]), _f(max(g["max_violation"])),
                         _f(_mean(g["tracking_rms_m"])), _f(_mean(g["db_size"]), 0),
                         _f(_mean(g["controllers_used"]), 0),
                         ", ".join(_f(x, 1) for x in g["intermediate_per_lap"])])
        out += [f"### {sc}", "", *_table(head, rows)]
    return out


def _frequency(groups: dict) -> list[str]:
    rows = [[sc, var, r["row"], f"{r['k']} / {r['n']}",
             "n/a" if r["freq"] is None else f"{r['freq']:.2e}",
             f"[{r['cp_low']:.1e}, {r['cp_high']:.1e}]",
             f"[{r['wilson_low']:.1e}, {r['wilson_high']:.1e}]", r["alpha"],
             "yes" if r["consistent"] else "**no**"]
            for (sc, var), g in groups.items() for r in g.get("rows", [])
            if r["alpha"] is not None]
    return _section(
        "Per-constraint violation frequency against alpha",
        "k violating truth samples of n (pooled over seeds, controlled span), with 95% "
        "Clopper-Pearson and Wilson intervals. Samples 10 ms apart are correlated (a violation "
        "lasts several consecutive samples), so these intervals are narrower than the effective "
        "sample size warrants.",
        ["scenario", "variant", "row", "k / n", "freq", "CP 95%", "Wilson 95%", "alpha",
         "consistent (CP low <= alpha)"], rows)


def _timing_cell(t: dict) -> str:
    if not t.get("n"):
        return "-"
    return (f"{t['n']}: {t['mean']:.0f} ± {t['std']:.0f}, {t['p50']:.0f} / {t['p99']:.0f}, "
            f"{t['max']:.0f}")


def _compute(groups: dict, jobs=()) -> list[str]:
    """``jobs``: the --jobs values of the invocations that flew (campaign_time)."""
    rows = [[sc, var, _timing_cell(g["query_us"]["hit"]),
             _timing_cell(g["query_us"]["intermediate"]), _timing_cell(g["cycle_us"]["all"])]
            for (sc, var), g in groups.items() if g["runs"]]
    parallel = (f"{' or '.join(str(j) for j in jobs)} flight(s) at a time" if jobs
                else "flights in parallel as recorded")
    return _section(
        "Compute time (Table 1)",
        f"Microseconds per control cycle on this machine (lockstep, {parallel}, sharing the "
        "cores with whatever else ran: see the load average above): database query on hits, "
        "the intermediate controller on misses (query + online solve), and the whole cycle "
        "(state in -> setpoint out). n: mean ± std, p50 / p99 (median over seeds), max.",
        ["scenario", "variant", "query (hit)", "intermediate", "cycle"], rows)


def _cross_track(groups: dict) -> list[str]:
    rows = []
    for (sc, var), g in groups.items():
        if not g["runs"] or sc not in ("fan_wind_circle", "crosswind_linear"):
            continue
        m, s = g["cross_track_mean_per_lap"], g["cross_track_std_per_lap"]
        rows += [[sc, var, k + 1, *(f"{_f(m[i][k], 4)} / {_f(s[i][k], 4)}" for i in range(3)),
                  _f(g["cross_track_rms_per_lap"][k], 4)] for k in range(len(m[0]))]
    return _section(
        "Cross-track error per lap (Table 2, Fig. 8)",
        "Signed error of the true position from its nearest point on the reference path, "
        "mean / std per axis (north, east, down) in m, averaged over seeds.",
        ["scenario", "variant", "lap", "north", "east", "down", "RMS |e|"], rows)


def _missing(groups: dict) -> list[str]:
    lost = [(k, m) for k, g in groups.items() for m in g.get("missing", [])]
    if not lost:
        return []
    return ["## Failed and incomplete flights", "",
            "Left out of every table and claim above (only flights that completed their "
            "mission are pooled); the next invocation flies them again.", "",
            *(f"- {sc}/{var} seed {m['seed']}: {m['status']}: {_cell(m['why'])}"
              for (sc, var), m in lost), ""]


def write_results(path: Path, groups: dict, claims: list[dict], history: list[dict],
                  figures: list[Path], quick: bool, specs, paper: list[dict] = (),
                  code: str = "") -> None:
    """``code``: the code the pooled flights were flown with (a line of text, or "")."""
    ct = campaign_time(history)
    lines = ["# Evaluation results" + (" (--quick)" if quick else ""), "",
             f"Generated by `repc-companion evaluate{' --quick' if quick else ''}` on "
             f"{time.strftime('%Y-%m-%d %H:%M')}: {len(specs)} planned flights, lockstep SITL "
             "(plant and daemon as separate processes on loopback, seeded). Every metric is "
             "computed from the plant's truth log. Flight time: "
             f"{ct['wall_s'] / 60:.1f} min wall for {ct['flights']} flights in "
             f"{ct['invocations']} invocation(s)"
             + (f" ({ct['interrupted']} interrupted)" if ct["interrupted"] else "")
             + f", jobs {ct['jobs']}, load average (1/5/15 min) at start/end {ct['load']}."
             + (f" {code}" if code else ""), ""]
    sets = specs[0].sets if specs else ()
    if sets:
        lines += ["Every flight with " + ", ".join(f"`{x}`" for x in sets)
                  + " (`--set`, after each variant's own settings).", ""]
    if paper:
        lines += _claims("The paper's claims", paper)
    lines += _claims("Acceptance (issue 6)", claims)
    lines += ["Criteria: `repc_companion/evaluate/claims.py`.", ""]
    lines += _flights(groups) + _frequency(groups) + _compute(groups, ct["jobs"])
    lines += _cross_track(groups)
    if figures:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})"
                                       for p in figures] + [""]
    lines += _missing(groups)
    write_text(path, "\n".join(lines))
