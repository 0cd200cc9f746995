"""The experience database on disk for the daemon (DESIGN.md section 6).

Loaded at start; a corrupt or mismatched file is moved aside (``<name>.rejected-<UTC time>``)
with a clear message and the flight starts with an empty table: it is never silently lost or
overwritten. Saves are atomic (``control.persistence``) and run in a background thread from a
snapshot taken between cycles (``ExperienceDatabase.snapshot``: tuples, converted and encoded
in the thread, a chunk of entries at a time behind ``gate``, the loop's quiet window):
``after_change_s`` after the table changed (an entry added or evicted: a crash loses at most
that much of what was learned), every ``period_s`` otherwise (importances and hit counts),
and at shutdown.
"""

from __future__ import annotations

import threading
from pathlib import Path

from repc_companion.control.database import DatabaseSnapshot, ExperienceDatabase
from repc_companion.control.persistence import (
    DatabaseFileError,
    load_database,
    save_database,
)

from .logfiles import unused_path, utc_stamp


class DatabasePathError(Exception):
    """The database's directory cannot hold it (the message names the setting and path)."""


class DatabaseStore:
    def __init__(self, path, signature: dict, period_s: float = 30.0,
                 after_change_s: float = 1.0):
        self.path = Path(path)
        self.signature = signature
        self.period_s = float(period_s)
        self.after_change_s = float(after_change_s)
        self._saved_rev: int | None = None   # table revision of the last save (None: unsaved)
        self._last_save_s = float("-inf")
        self.saves = 0
        self.save_failures = 0      # counted, not listed: a failing disk fails every save
        self.last_error = ""
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.gate = None            # an object with wait(), called before each encoded chunk

    def load_into(self, db: ExperienceDatabase) -> tuple[int, str]:
        """Fill ``db`` from the file. Returns (entries loaded, message for the event log).

        Raises :class:`DatabasePathError` when the file's place cannot hold it (the directory
        is a file, no permission): nothing to move aside, and nothing could be saved."""
        try:
            n = load_database(self.path, db, self.signature)
            return n, f"loaded {n} experience entries from {self.path}"
        except FileNotFoundError:
            return 0, f"no experience database at {self.path}: starting empty"
        except (NotADirectoryError, IsADirectoryError, PermissionError) as exc:
            raise DatabasePathError(f"persistence.state_dir: cannot use {self.path} "
                                    f"({exc.strerror})") from None
        except (DatabaseFileError, OSError) as exc:
            aside = self._move_aside()
            return 0, f"{exc}; moved it to {aside} and started empty"

    def _move_aside(self) -> Path:
        stamp = utc_stamp()
        aside = unused_path(lambda k: self.path.with_name(f"{self.path.name}.rejected-{stamp}{k}"))
        self.path.rename(aside)
        return aside

    def mark_saved(self, revision: int, now_s: float) -> None:
        """The table at ``revision`` is what the file holds (just loaded, or just saved)."""
        self._saved_rev, self._last_save_s = revision, now_s

    def due(self, revision: int, now_s: float) -> bool:
        """A save is due: the table changed since the last save and ``after_change_s`` has
        passed since it, or ``period_s`` has (monotonic seconds)."""
        since = now_s - self._last_save_s
        return since >= self.period_s or (revision != self._saved_rev
                                          and since >= self.after_change_s)

    def save_if_due(self, db: ExperienceDatabase, now_s: float) -> bool:
        """Start a background save of ``db`` when one is due and none is running (a running
        one is waited for by the next cycle's call, never here)."""
        if not self.due(db.changes, now_s) or self.saving():
            return False
        self.mark_saved(db.changes, now_s)
        self._thread = threading.Thread(target=self._save, args=(db.snapshot(),),
                                        name="repc-dbsave", daemon=True)
        self._thread.start()
        return True

    def saving(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def save_now(self, snapshot: DatabaseSnapshot) -> None:
        """Save in this thread (at shutdown), after any running background save."""
        self.wait()
        self._save(snapshot)

    def wait(self, timeout_s: float = 10.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _save(self, snapshot: DatabaseSnapshot) -> None:
        with self._lock:
            try:
                save_database(self.path, snapshot, self.signature, self.gate)
                self.saves += 1
            except OSError as exc:
                self.last_error = f"saving {self.path}: {exc.strerror or exc}"
                self.save_failures += 1
                self._saved_rev = None     # the file is behind the table: due again

