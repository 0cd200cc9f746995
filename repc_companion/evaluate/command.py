"""`repc-companion evaluate`: fly the campaign (or ``--quick``), write DIR/RESULTS.md and
figures. Resumable: flights with a finished record under DIR/runs are not flown again."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from repc_companion.evaluate import plan


def add_arguments(p) -> None:
    p.add_argument("--out", required=True, help="campaign directory (records, RESULTS.md, PNGs)")
    p.add_argument("--scenarios", nargs="+", default=None, metavar="NAME",
                   help=f"subset of: {' '.join(plan.scenario_names())}")
    p.add_argument("--seeds", default=None,
                   help="seeds per comparison (default 10; --quick: 2); scenarios other than "
                        "linear_noise cap theirs (see RESULTS.md)")
    p.add_argument("--jobs", default="2", help="flights in parallel (default 2)")
    p.add_argument("--quick", action="store_true",
                   help="linear_noise only, Robust EPC vs EPC vs R-MPC; exit 1 unless the "
                        "acceptance ordering holds")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=YAML",
                   help="a daemon setting for every flight, after the variant's own (e.g. "
                        "--set controller.process_noise_accel_m_s2=1.0); a campaign directory "
                        "keeps the settings it was started with")


CAMPAIGN_FILE = "campaign.json"


def _check_sets(sets: list[str], scenarios: list[str]) -> None:
    """Every --set is a valid daemon setting in every scenario (one line naming it if not)."""
    import tempfile

    from repc_companion.cli import UserError
    from repc_companion.config import ConfigError, build_settings
    from repc_companion.demo.run import _overrides, demo_config

    try:
        extra = _overrides(sets)
        for sc in scenarios:
            build_settings(demo_config(sc, "robust-epc", 0, 0, Path(tempfile.gettempdir()),
                                       False, "px4", extra))
    except ConfigError as exc:
        text = str(exc)
        raise UserError(text if text.startswith("--set") else f"--set: {text}") from None


def _same_campaign(out: Path, sets: list[str]) -> None:
    """A campaign directory holds flights of one set of --set values: resuming it with
    others would mix them (records are not flown again)."""
    from repc_companion.cli import UserError

    path = out / CAMPAIGN_FILE
    try:
        before = json.loads(path.read_text()).get("sets", [])
    except FileNotFoundError:      # new, or started before --set existed (no overrides then)
        before = [] if any(out.glob("runs/*/*/*.json")) else None
    except (OSError, ValueError, AttributeError) as exc:
        raise UserError(f"{path}: unreadable ({exc}); remove it or use another --out") from None
    if before is None:
        path.write_text(json.dumps({"sets": sets}, indent=1))
    elif before != sets:
        raise UserError(f"--out {out} holds flights flown with --set {before or 'nothing'}, "
                        f"not {sets or 'nothing'}: use another --out")


def _positive_int(option: str, value, cap: int):
    from repc_companion.cli import UserError

    try:
        v = int(value)
    except (TypeError, ValueError):
        v = None
    if v is None or not 1 <= v <= cap:
        raise UserError(f"{option}: expected an integer from 1 to {cap}, got {value!r}")
    return v


def run(args) -> int:
    from repc_companion.cli import UserError

    jobs = _positive_int("--jobs", args.jobs, 64)
    campaign = plan.QUICK if args.quick else plan.CAMPAIGN
    seeds = _positive_int("--seeds", args.seeds, 1000) if args.seeds is not None else (
        plan.QUICK_SEEDS if args.quick else 10)
    names = plan.scenario_names(campaign)
    if args.scenarios:
        bad = [s for s in args.scenarios if s not in names]
        if bad:
            raise UserError(f"--scenarios: unknown scenario {bad[0]!r} (choose from "
                            f"{', '.join(names)})")
    _check_sets(args.set, args.scenarios or names)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"--out: cannot create {str(out)!r} ({exc.strerror})") from None
    _same_campaign(out, args.set)
    if not args.no_figures:
        from repc_companion.evaluate.figures import require_matplotlib

        require_matplotlib()
    specs = plan.build(seeds, args.scenarios, campaign, tuple(args.set))
    load0 = os.getloadavg()
    t0 = time.monotonic()
    from repc_companion.evaluate.runner import load_records, run_plan

    res = run_plan(specs, out, jobs)
    res.update(jobs=jobs, seeds=seeds, quick=args.quick, planned=len(specs), sets=args.set,
               load_avg_start=[round(x, 2) for x in load0],
               load_avg_end=[round(x, 2) for x in os.getloadavg()],
               started_unix_s=round(time.time() - (time.monotonic() - t0), 1))
    log = out / "invocations.json"
    history = json.loads(log.read_text()) if log.exists() else []
    history.append(res)
    log.write_text(json.dumps(history, indent=1))
    keys = {s.key for s in specs}
    records = [r for r in load_records(out) if r["key"] in keys]
    from repc_companion.evaluate.aggregate import summarize_all
    from repc_companion.evaluate.claims import all_claims, paper_claims
    from repc_companion.evaluate.results_md import write_results

    groups = summarize_all(records)
    claims = all_claims(groups, records, min_seeds=seeds if args.quick else 10)
    figures = []
    if not args.no_figures:
        from repc_companion.evaluate.figures import write_figures

        figures = write_figures(records, groups, out)
    paper = paper_claims(groups, claims)
    write_results(out / "RESULTS.md", groups, claims, history, figures, quick=args.quick,
                  specs=specs, paper=paper)
    failed = [r["key"] for r in records if r["status"] != "ok"]
    print(f"repc-companion evaluate: {len(records) - len(failed)} of {len(specs)} flights "
          f"finished ({res['flown']} flown now in {res['wall_s']:.0f} s, jobs {jobs}); "
          f"{out / 'RESULTS.md'}")
    for c in [*paper, *claims]:
        print(f"  {c['id']} {c['title']}: {c['outcome']}")
    if failed:
        print(f"  failed (retried by the next invocation): {', '.join(failed)}",
              file=sys.stderr)
    if args.quick:
        c = claims[0]
        if c["outcome"] != "reproduces":
            print(f"repc-companion evaluate --quick: acceptance ordering does not hold: "
                  f"{c['measured']} (criterion: {c['criterion']})", file=sys.stderr)
            return 1
        print(f"  quick acceptance ordering holds: {c['measured']}")
    return 1 if failed else 0
