"""The experience database on disk for the daemon (DESIGN.md section 6).

Loaded at start; a corrupt or mismatched file is moved aside (``<name>.rejected-<UTC time>``)
with a clear message and the flight starts with an empty table: it is never silently lost or
overwritten. Saves are atomic (``control.persistence``) and run in a background thread from a
snapshot taken between cycles, periodically and at shutdown.
"""

from __future__ import annotations

import threading
from pathlib import Path

from repc_companion.control.database import ExperienceDatabase
from repc_companion.control.persistence import (
    DatabaseFileError,
    load_database,
    save_database,
)

from .logfiles import unused_path, utc_stamp


class DatabaseStore:
    def __init__(self, path, signature: dict):
        self.path = Path(path)
        self.signature = signature
        self.saves = 0
        self.save_failures = 0      # counted, not listed: a failing disk fails every save
        self.last_error = ""
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def load_into(self, db: ExperienceDatabase) -> tuple[int, str]:
        """Fill ``db`` from the file. Returns (entries loaded, message for the event log)."""
        try:
            n = load_database(self.path, db, self.signature)
            return n, f"loaded {n} experience entries from {self.path}"
        except FileNotFoundError:
            return 0, f"no experience database at {self.path}: starting empty"
        except (DatabaseFileError, OSError) as exc:
            aside = self._move_aside()
            return 0, f"{exc}; moved it to {aside} and started empty"

    def _move_aside(self) -> Path:
        stamp = utc_stamp()
        aside = unused_path(lambda k: self.path.with_name(f"{self.path.name}.rejected-{stamp}{k}"))
        self.path.rename(aside)
        return aside

    def save_async(self, snapshot: dict) -> bool:
        """Write ``snapshot`` (``db.to_dict()``) in the background; skipped while one runs."""
        if self._thread is not None and self._thread.is_alive():
            return False
        self._thread = threading.Thread(target=self._save, args=(snapshot,),
                                        name="repc-dbsave", daemon=True)
        self._thread.start()
        return True

    def save_now(self, snapshot: dict) -> None:
        self.wait()
        self._save(snapshot)

    def wait(self, timeout_s: float = 10.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _save(self, snapshot: dict) -> None:
        with self._lock:
            try:
                save_database(self.path, _Snapshot(snapshot), self.signature)
                self.saves += 1
            except OSError as exc:
                self.last_error = f"saving {self.path}: {exc.strerror or exc}"
                self.save_failures += 1


class _Snapshot:
    """Adapter: ``save_database`` takes an object with ``to_dict``."""

    def __init__(self, data: dict):
        self._data = data

    def to_dict(self) -> dict:
        return self._data
