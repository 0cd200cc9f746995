"""`repc-companion logs [PATH ...]`: one line per flight log, so that an operator finds the
flight that crashed or failed among the kept ones (``log.keep``).

A directory stands for its ``*.mcap`` files, oldest first. Per log: the vehicle, the span of
its messages (the daemon's clock), whether its writer finished it ("cut short": the daemon
was killed, crashed or lost power, or it is still flying), whether a chunk of it is damaged,
how the flight ended (the closing ``summary`` event's state and stop reason) and its events
of severity warning and above. A finished log is read through its index: only its events
channel is read (and checked: a damaged chunk without events goes unnoticed here; `report`
reads them all).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

DEFAULT_DIR = "/var/log/repc-companion"      # systemd's LogsDirectory for the unit
_WORST = ("critical", "error", "warning")
_DAEMON = ("state", "control", "events")


def add_arguments(p) -> None:
    p.add_argument("paths", nargs="*", default=[DEFAULT_DIR],
                   help=f"log files or directories (default {DEFAULT_DIR})")
    p.add_argument("--json", action="store_true", help="one JSON object per log")


def _files(paths) -> list[Path]:
    from repc_companion.cli import UserError

    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            out += sorted(p.glob("*.mcap"), key=lambda f: (f.stat().st_mtime, f.name))
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"{raw}: no such file or directory")
    return out


def describe(path) -> dict:
    """What one log says about its flight (see the module docstring); ``error`` for a file
    that cannot be read as a flight log."""
    from repc_companion.telemetry.keys import split_topic
    from repc_companion.telemetry.mcap_log import LogFile

    path = os.fspath(path)
    row: dict = {"path": path, "bytes": os.path.getsize(path)}
    try:
        log = LogFile(path)
        ours = {t: p for t in log.topics() if (p := split_topic(t)) is not None}
        topics = [t for t, (_vid, ch) in ours.items() if ch == "events"]
        events = [json.loads(m.data) for _s, _c, m in log.messages(topics)]
    except (OSError, ValueError) as exc:
        return {**row, "error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__}
    daemon = [e for e in events if isinstance(e, dict) and "kind" in e]
    span = log.time_span_s()
    summary = next((e.get("data") for e in reversed(daemon) if e.get("kind") == "summary"
                    and isinstance(e.get("data"), dict)), None)
    severe = {sev: [e["kind"] for e in daemon if e.get("severity") == sev] for sev in _WORST}
    row.update(
        vehicle=next((vid for vid, ch in ours.values() if ch in _DAEMON), None),
        t_first_s=None if span is None else round(span[0], 2),
        t_last_s=None if span is None else round(span[1], 2),
        finished=not log.truncated,
        damaged=log.damaged or None,
        state=summary.get("state") if summary else None,
        stop_reason=summary.get("stop_reason") if summary else None,
        severe=severe)
    return row


def _line(r: dict) -> str:
    size = f"{r['bytes'] / 1e6:6.1f} MB"
    name = Path(r["path"]).name
    if "error" in r:
        return f"{name}  {size}  unreadable: {r['error']}"
    span = ("no messages" if r["t_first_s"] is None else
            f"t {r['t_first_s']:.1f}-{r['t_last_s']:.1f} s")
    how = (f"{r['state']}" + (f" ({r['stop_reason']})" if r["stop_reason"] else "")
           if r["state"] else "no closing summary")
    end = "finished" if r["finished"] else "CUT SHORT (killed, crashed or still flying)"
    if r.get("damaged"):
        end += f", DAMAGED ({r['damaged']})"
    worst = [f"{sev} {len(k)}: {', '.join(dict.fromkeys(k))}"
             for sev, k in r["severe"].items() if k]
    return (f"{name}  {size}  {r['vehicle'] or '-'}  {span}  {end}  {how}"
            + (f"  [{'; '.join(worst)}]" if worst else ""))


def run(args) -> int:
    rows = [describe(f) for f in _files(args.paths)]
    for r in rows:
        print(json.dumps(r) if args.json else _line(r), file=sys.stdout)
    if not rows:
        print(f"no flight logs in {', '.join(args.paths)}", file=sys.stderr)
        return 1
    return 0
