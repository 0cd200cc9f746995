"""`repc-companion evaluate`: fly the campaign (or ``--quick``), write DIR/RESULTS.md and
figures. Resumable: flights with a finished record under DIR/runs are not flown again (see
runner.py for what "finished" takes). Ctrl-C stops every flight and exits 130, with the
invocation's time and finished flights kept (DIR/invocations.json)."""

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
    p.add_argument("--jobs", default="2",
                   help="flights in parallel (default 2; at most one per usable core)")
    p.add_argument("--quick", action="store_true",
                   help="linear_noise only, Robust EPC vs EPC vs R-MPC; exit 1 unless the "
                        "acceptance ordering holds")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=YAML",
                   help="a daemon setting for every flight, after the variant's own (e.g. "
                        "--set controller.process_noise_accel_m_s2=1.0); a campaign directory "
                        "keeps the settings it was started with")
    p.add_argument("--code-changed", choices=("refuse", "refly", "reuse"), default="refuse",
                   help="when DIR holds finished flights flown with other code (the daemon's, "
                        "the demo's or the plant's sources): stop and say so (default), fly "
                        "them again, or keep them (RESULTS.md then names each version)")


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
        from repc_companion.evaluate.files import write_json

        write_json(path, {"sets": sets}, indent=1)
    elif before != sets:
        raise UserError(f"--out {out} holds flights flown with --set {before or 'nothing'}, "
                        f"not {sets or 'nothing'}: use another --out")


def _positive_int(option: str, value, cap: int | None):
    from repc_companion.cli import UserError

    try:
        v = int(value)
    except (TypeError, ValueError):
        v = None
    if v is None or v < 1 or (cap is not None and v > cap):
        raise UserError(f"{option}: expected " + (f"an integer from 1 to {cap}" if cap
                                                  else "a positive integer") + f", got {value!r}")
    return v


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _jobs(value) -> int:
    """--jobs, at most one flight per usable core (a note on stderr when it is cut)."""
    jobs = _positive_int("--jobs", value, None)
    cores = usable_cores()
    if jobs > cores:
        print(f"repc-companion evaluate: --jobs {jobs} is more than the {cores} core(s) this "
              f"process may use: flying {cores} at a time (more change the flights' outcomes)",
              file=sys.stderr)
        return cores
    return jobs


def _describe(code: dict | None) -> str:
    if not code or not code.get("source"):
        return "code not recorded (flown before records kept it)"
    return f"source {code['source']}" + (f", git {code['git']}" if code.get("git") else "")


def _refly_other_code(specs, out: Path, code: dict, choice: str) -> bool:
    """--code-changed: whether finished flights flown with other code are flown again
    (refly) or kept (reuse); refuse (the default) stops here, naming both options, when
    there are any."""
    from repc_companion.cli import UserError
    from repc_companion.evaluate.runner import read_record, record_source, record_status

    if choice != "refuse":
        return choice == "refly"
    other = {}
    for s in specs:
        rec = read_record(s.record_path(out))
        if rec and record_status(rec) == "ok" and record_source(rec) != code["source"]:
            other.setdefault(_describe(rec.get("code")), []).append(s.key)
    if other:
        n = sum(len(v) for v in other.values())
        raise UserError(f"--out {out} holds {n} finished flight(s) flown with other code "
                        f"({'; '.join(other)}) than this ({_describe(code)}): "
                        "--code-changed refly flies them again, --code-changed reuse keeps "
                        "them")
    return True


def _read_history(path: Path) -> list[dict]:
    """The invocations so far (DIR/invocations.json). An unreadable file (torn, edited) is
    moved aside with a note: it only feeds the campaign time, no flight is lost."""
    from repc_companion.cli import UserError

    try:
        history = json.loads(path.read_text())
        if isinstance(history, list) and all(isinstance(h, dict) for h in history):
            return history
        why = "not a list of invocations"
    except FileNotFoundError:
        return []
    except (OSError, ValueError) as exc:
        why = str(exc)
    aside = path.with_name(f"{path.name}.unreadable-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        os.replace(path, aside)
    except OSError as exc:
        raise UserError(f"{path}: unreadable ({why}) and cannot be moved aside "
                        f"({exc.strerror or exc}): remove it") from None
    print(f"repc-companion evaluate: {path} was unreadable ({why}): moved to {aside.name}; "
          "the campaign time in RESULTS.md counts the invocations from this one on",
          file=sys.stderr)
    return []


def run(args) -> int:
    stats: dict = {}
    try:
        return _run(args, stats)
    except KeyboardInterrupt:
        stopped = stats.get("stopped", 0)
        print(f"repc-companion evaluate: interrupted: {stats.get('flown', 0)} flight(s) "
              "finished this time are kept"
              + (f", {stopped} stopped unfinished" if stopped else "")
              + "; the same command resumes the campaign", file=sys.stderr)
        return 130


def _run(args, stats: dict) -> int:
    from repc_companion.cli import UserError

    jobs = _jobs(args.jobs)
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
    from repc_companion.evaluate.files import write_json
    from repc_companion.evaluate.provenance import code_identity
    from repc_companion.evaluate.runner import Job, failed_record, load_records, run_plan

    code = code_identity()
    refly = _refly_other_code(specs, out, code, args.code_changed)
    log = out / "invocations.json"
    history = _read_history(log)
    entry = {"jobs": jobs, "seeds": seeds, "quick": args.quick, "planned": len(specs),
             "sets": args.set, "code": code, "load_avg_start": _load(),
             "started_unix_s": round(time.time(), 1)}
    finished = False
    try:
        run_plan(specs, out, jobs, code=code, refly_other_code=refly, stats=stats)
        finished = True
    finally:            # an interrupted invocation's time and flights count too
        entry.update({k: stats.get(k, 0) for k in ("flown", "failed", "incomplete")},
                     wall_s=stats.get("wall_s", 0.0), load_avg_end=_load(),
                     interrupted=not finished)
        history.append(entry)
        write_json(log, history, indent=1)
    found = {r["key"]: r for r in load_records(out)}
    # a planned flight without a record (none should be left) is reported, not skipped
    records = sorted((found.get(s.key) or failed_record(Job.of(s, out), "no record")
                      for s in specs),
                     key=lambda r: (r["scenario"], r["variant"]["name"], r["seed"]))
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
                  specs=specs, paper=paper, code=_code_note(records))
    lost = [f"{r['key']} ({r['status']})" for r in records if r["status"] != "ok"]
    print(f"repc-companion evaluate: {len(records) - len(lost)} of {len(specs)} flights "
          f"finished ({entry['flown']} flown now in {entry['wall_s']:.0f} s, jobs {jobs}); "
          f"{out / 'RESULTS.md'}")
    for c in [*paper, *claims]:
        print(f"  {c['id']} {c['title']}: {c['outcome']}")
    if lost:
        print(f"  not finished, left out of the results (flown again by the next invocation): "
              f"{', '.join(lost)}", file=sys.stderr)
    if args.quick:
        c = claims[0]
        if c["outcome"] != "reproduces":
            print(f"repc-companion evaluate --quick: acceptance ordering does not hold: "
                  f"{c['measured']} (criterion: {c['criterion']})", file=sys.stderr)
            return 1
        print(f"  quick acceptance ordering holds: {c['measured']}")
    return 1 if lost else 0


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _code_note(records: list[dict]) -> str:
    """RESULTS.md's line on the code the pooled flights were flown with."""
    from collections import Counter

    codes = Counter(_describe(r.get("code")) for r in records if r["status"] == "ok")
    if len(codes) <= 1:
        return f"Flights flown with {next(iter(codes))}." if codes else ""
    return (f"Flights flown with {len(codes)} versions of the code (--code-changed reuse): "
            + "; ".join(f"{n} with {c}" for c, n in codes.most_common()) + ".")
