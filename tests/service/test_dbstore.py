"""When the daemon saves the experience database (service/dbstore.py): soon after an entry is
added or evicted, so a crash loses at most ``after_change_s`` of what was learned; otherwise
every ``period_s`` (importances, hit counts). A failed save leaves the table due again."""

from __future__ import annotations

import json

import pytest

from repc_companion.control.database import ExperienceDatabase
from repc_companion.service.dbstore import DatabaseStore

SIG = {"n": 6, "m": 3, "horizon": 2}


def _entries(path) -> list[list[int]]:
    return [e["active"] for e in json.loads(path.read_text())["database"]["entries"]]


def _store(tmp_path, **kw) -> tuple[DatabaseStore, ExperienceDatabase]:
    store = DatabaseStore(tmp_path / "db.json", SIG, **kw)
    db = ExperienceDatabase(capacity=3)
    store.mark_saved(db.changes, 0.0)
    return store, db


@pytest.mark.parametrize(("changed", "since_s", "due"), [
    (False, 0.5, False), (False, 29.9, False), (False, 30.0, True),   # periodic only
    (True, 0.5, False), (True, 1.0, True), (True, 29.0, True),        # soon after a change
])
def test_a_save_is_due_soon_after_a_change_and_periodically_otherwise(tmp_path, changed,
                                                                      since_s, due):
    store, db = _store(tmp_path, period_s=30.0, after_change_s=1.0)
    if changed:
        db.add((1, 2), now=1.0)
    assert store.due(db.changes, since_s) is due


def test_an_added_entry_reaches_the_file_after_change_delay(tmp_path):
    store, db = _store(tmp_path, period_s=30.0, after_change_s=1.0)
    db.add((4,), now=1.0)
    assert not store.save_if_due(db, 0.4)                  # too soon after the last save
    assert store.save_if_due(db, 1.2)
    store.wait()
    assert _entries(store.path) == [[4]] and store.saves == 1
    assert not store.save_if_due(db, 1.5)                  # nothing new: not rewritten
    for k, t in ((5, 1.6), (6, 1.7)):                      # a burst: one save for both
        db.add((k,), now=t)
    assert not store.save_if_due(db, 2.1)
    assert store.save_if_due(db, 2.3)
    store.wait()
    assert sorted(_entries(store.path)) == [[4], [5], [6]] and store.saves == 2
    db.add((7,), now=3.0)                                  # capacity 3: evicts entry (4,)
    assert store.save_if_due(db, 3.4)
    store.wait()
    assert sorted(_entries(store.path)) == [[5], [6], [7]]


def test_a_failed_save_is_due_again_and_counted(tmp_path):
    store, db = _store(tmp_path, period_s=30.0, after_change_s=1.0)
    store.path.mkdir()                                     # a directory where the file goes
    db.add((1,), now=1.0)
    assert store.save_if_due(db, 1.0)
    store.wait()
    assert store.save_failures == 1 and str(store.path) in store.last_error
    assert not store.due(db.changes, 1.5)                  # not hammered: after_change_s
    assert store.due(db.changes, 2.0)
    store.path.rmdir()
    assert store.save_if_due(db, 2.0)
    store.wait()
    assert _entries(store.path) == [[1]] and store.saves == 1


def test_the_background_save_waits_at_the_gate_per_chunk(tmp_path):
    """The saver's encoding runs behind the loop's quiet window, a chunk of entries at a time;
    the save at shutdown takes a snapshot too."""
    class Gate:
        waits = 0

        def wait(self):
            Gate.waits += 1

    store, db = _store(tmp_path, period_s=30.0, after_change_s=1.0)
    store.gate = Gate()
    db.add((1,), now=1.0)
    assert store.save_if_due(db, 1.0)
    store.wait()
    assert Gate.waits == 1 and _entries(store.path) == [[1]]
    db.add((2,), now=2.0)
    store.save_now(db.snapshot())
    assert Gate.waits == 2 and sorted(_entries(store.path)) == [[1], [2]]
