"""The campaign directory's files, written atomically (``repc_companion.atomicfile``): a
crash or a signal midway leaves the previous file (or none), never half of one; two
invocations writing the same file never mix theirs."""

from __future__ import annotations

import json
from pathlib import Path

from repc_companion.atomicfile import write_bytes_atomic


def write_text(path: Path, text: str) -> None:
    write_bytes_atomic(path, text.encode())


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
