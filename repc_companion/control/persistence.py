"""The experience database on disk (the paper's M_prior, DESIGN.md section 6).

Format: JSON ``{"format": "repc-experience-db", "version": 1, "signature": {...},
"database": {...}}``. The signature records the problem layout (n, m, N and the constraint
rows, hashed) so that active sets, which are row indices, are never applied to a different
problem: a mismatched or unreadable file raises ``DatabaseFileError`` with a clear message and
is left untouched. Writes are atomic (temp file in the same folder, fsync, rename, fsync of the
folder), so a crash leaves either the old or the new file, never a torn one.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from repc_companion.atomicfile import write_bytes_atomic
from repc_companion.control.database import ExperienceDatabase
from repc_companion.control.settings import EPCSettings

FORMAT = "repc-experience-db"
VERSION = 1


class DatabaseFileError(Exception):
    """A database file that cannot be used (unreadable, wrong format, other problem)."""


def problem_signature(settings: EPCSettings) -> dict:
    """What an active set's row indices mean: dimensions, horizon and constraint rows."""
    h = hashlib.sha256()
    for arr in (settings.state_constraints.G, settings.input_constraints.G):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        h.update(str(arr.shape).encode())
    return {
        "n": int(settings.n),
        "m": int(settings.m),
        "horizon": int(settings.horizon),
        "state_rows": int(settings.state_constraints.rows),
        "input_rows": int(settings.input_constraints.rows),
        "constraint_rows_sha256": h.hexdigest(),
    }


ENCODE_CHUNK = 32    # entries per json.dumps call in encode_database


def encode_database(data: dict, signature: dict, gate=None) -> bytes:
    """The file's bytes for ``data`` (``ExperienceDatabase.to_dict()``, "entries" last): exactly
    ``json.dumps(payload, separators=(",", ":"))``, encoded ``ENCODE_CHUNK`` entries per call.

    A saver thread holds the interpreter for all of one ``json.dumps`` call (1.7 ms for 300
    entries, 56 ms for 10000), which delays the control loop's thread; in chunks it holds it
    for about 0.2 ms at a time, and ``gate.wait()`` (any object with ``wait()``, e.g. the
    daemon's quiet window) runs before each chunk."""
    head = {"format": FORMAT, "version": VERSION, "signature": signature,
            "database": {k: v for k, v in data.items() if k != "entries"}}
    entries = data["entries"]
    parts = [json.dumps(head, separators=(",", ":"))[:-2]]   # drop the closing "}}"
    parts.append(',"entries":[' if len(head["database"]) else '"entries":[')
    for k in range(0, len(entries), ENCODE_CHUNK):
        if gate is not None:
            gate.wait()
        chunk = json.dumps(entries[k:k + ENCODE_CHUNK], separators=(",", ":"))[1:-1]
        parts.append(chunk if k == 0 else "," + chunk)
    parts.append("]}}")
    return "".join(parts).encode()


def save_database(path, db, signature: dict, gate=None) -> None:
    """Write ``db`` (anything with ``to_dict()``: an ``ExperienceDatabase`` or its
    ``DatabaseSnapshot``) to ``path`` atomically; ``gate`` as in :func:`encode_database`."""
    path = Path(path)
    data = encode_database(db.to_dict(), signature, gate)
    write_bytes_atomic(path, data)


def load_database(path, db: ExperienceDatabase, signature: dict) -> int:
    """Fill ``db`` from ``path``; returns the number of entries loaded.

    Raises ``FileNotFoundError`` when there is no file and ``DatabaseFileError`` when the file
    is unreadable, of another format or version, or was written for another problem layout.
    """
    path = Path(path)
    raw = path.read_bytes()
    try:
        payload = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatabaseFileError(f"{path}: not a readable database file ({exc})") from None
    fmt = payload.get("format") if isinstance(payload, dict) else None
    if fmt != FORMAT:
        raise DatabaseFileError(f"{path}: not a repc experience database (format {fmt!r})")
    if payload.get("version") != VERSION:
        raise DatabaseFileError(f"{path}: database version {payload.get('version')!r}, this "
                                f"build reads version {VERSION}")
    stored = payload.get("signature")
    if stored != signature:
        stored_d = stored if isinstance(stored, dict) else {}
        diffs = [f"{k}: file {stored_d.get(k)!r} vs now {signature[k]!r}"
                 for k in signature if stored_d.get(k) != signature[k]]
        raise DatabaseFileError(f"{path}: written for another problem layout ({'; '.join(diffs)})")
    data = payload.get("database")
    try:
        entries = data["entries"]
        rows = signature["horizon"] * (signature["state_rows"] + signature["input_rows"])
        for e in entries:
            active = [int(i) for i in e["active"]]
            if any(i < 0 or i >= rows for i in active) or len(set(active)) != len(active):
                raise ValueError(f"entry {e.get('id')!r} has row indices outside 0..{rows - 1}")
            float(e["importance"])
            float(e["created"])
        db.load_dict(data)
    except (KeyError, TypeError, ValueError) as exc:
        raise DatabaseFileError(f"{path}: malformed database entries ({exc})") from None
    return len(db)
