"""The campaign directory's files, written atomically: into a temporary file next to the
target, flushed to disk, then renamed over it. A crash or a signal midway leaves the previous
file (or none), never half of one; two invocations writing the same file never mix theirs."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path


def write_text(path: Path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_json(path: Path, obj, indent: int | None = None) -> None:
    """``obj`` as JSON (compact unless ``indent``), atomically."""
    write_text(path, json.dumps(obj, indent=indent,
                                separators=None if indent else (",", ":")))


def read_json(path: Path):
    """The parsed file, or None when it is missing, unreadable or not JSON (torn)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
