"""The flight log's file on disk: a new run never overwrites an earlier flight's log.

``log.path`` names the current run's log (e.g. ``/var/log/repc-companion/flight.mcap``). At
start a non-empty file there, the previous run's (or the one a crash or power loss left
behind, which systemd's restart would otherwise truncate), is renamed to
``<stem>-<UTC time of its last write>.mcap`` beside it (``-1``, ``-2``, ... if taken). Then
only the newest ``log.keep`` of those earlier logs stay (0: all), so a boot loop cannot fill
the disk; "newest" is by last write, and the one just moved aside always stays (with a
clock stepped back it would otherwise look oldest). The file names sort by time; the current
log keeps the configured name, so ``repc-companion report <log.path>`` is always the latest
flight.
"""

from __future__ import annotations

import datetime as _dt
import re
from collections.abc import Callable
from pathlib import Path


class LogPathError(Exception):
    """The log's directory or an earlier log cannot be handled (message names the path)."""


def utc_stamp(t_s: float | None = None) -> str:
    """``YYYYmmddTHHMMSSZ`` of the Unix time ``t_s`` (now when None)."""
    t = _dt.datetime.now(_dt.UTC) if t_s is None else _dt.datetime.fromtimestamp(t_s, _dt.UTC)
    return t.strftime("%Y%m%dT%H%M%SZ")


def unused_path(name: Callable[[str], Path]) -> Path:
    """``name("")``, or ``name("-1")``, ``name("-2")``, ... : the first that does not exist."""
    p, k = name(""), 0
    while p.exists():
        k += 1
        p = name(f"-{k}")
    return p


def _earlier_logs(path: Path) -> list[Path]:
    pat = re.compile(re.escape(path.stem) + r"-\d{8}T\d{6}Z(-\d+)?" + re.escape(path.suffix)
                     + "$")
    return sorted((p for p in path.parent.iterdir() if pat.match(p.name) and p.is_file()),
                  key=lambda p: (p.stat().st_mtime, p.name))


def prepare_log_path(path, keep: int) -> tuple[Path | None, list[Path]]:
    """Make ``path`` free for a new log: (where the earlier log went or None, the earlier
    logs deleted to keep ``keep``). Creates the directory. Raises :class:`LogPathError`."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        moved = None
        if path.is_file() and path.stat().st_size > 0:
            stamp = utc_stamp(path.stat().st_mtime)
            moved = unused_path(lambda k: path.with_name(f"{path.stem}-{stamp}{k}{path.suffix}"))
            path.rename(moved)
        elif path.exists() and not path.is_file():
            raise LogPathError(f"log.path {str(path)!r}: exists and is not a file")
        deleted = []
        if keep > 0:
            # the log just moved aside is the latest flight whatever its time says (a clock
            # that stepped back, no RTC battery and no time source yet): never deleted
            earlier = [p for p in _earlier_logs(path) if p != moved]
            for old in earlier[: max(0, len(earlier) + (moved is not None) - keep)]:
                old.unlink()
                deleted.append(old)
        return moved, deleted
    except OSError as exc:
        where = exc.filename or path
        raise LogPathError(f"log.path {str(path)!r}: {exc.strerror or exc} ({where})") from None
