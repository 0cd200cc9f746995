"""Atomic file writes: into a temporary file beside the target, fsynced, renamed over it,
then the folder fsynced. A crash, a signal or a full disk midway leaves the previous file (or
none), never part of one; the temporary file is removed on failure. Pure os calls (no
threads), for every layer that keeps files: the experience database, the campaign's files."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_bytes_atomic(path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically (its folder is created). Raises ``OSError``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
