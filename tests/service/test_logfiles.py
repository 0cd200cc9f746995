"""service/logfiles.py: a new run never overwrites an earlier flight log; bounded history."""

from __future__ import annotations

import os

import pytest

from repc_companion.service.logfiles import LogPathError, prepare_log_path, utc_stamp


def _log(path, text="x", mtime=None):
    path.write_text(text)
    if mtime is not None:
        os.utime(path, (mtime, mtime))
    return path


def test_no_earlier_log_creates_the_directory(tmp_path):
    path = tmp_path / "a" / "b" / "flight.mcap"
    assert prepare_log_path(path, keep=20) == (None, [])
    assert path.parent.is_dir() and not path.exists()


def test_an_earlier_log_is_renamed_by_its_last_write_time(tmp_path):
    t = 1_797_000_000.0                      # 2026-12-11T14:40:00Z
    path = _log(tmp_path / "flight.mcap", "earlier flight", mtime=t)
    moved, deleted = prepare_log_path(path, keep=20)
    assert moved == tmp_path / f"flight-{utc_stamp(t)}.mcap" and deleted == []
    assert moved.read_text() == "earlier flight" and not path.exists()
    assert utc_stamp(t) == "20261211T144000Z"
    # the same second again (a fast boot loop): a suffix, nothing overwritten
    _log(path, "second", mtime=t)
    moved2, _ = prepare_log_path(path, keep=20)
    assert moved2 == tmp_path / f"flight-{utc_stamp(t)}-1.mcap"
    assert moved.read_text() == "earlier flight" and moved2.read_text() == "second"


def test_an_empty_file_is_just_reused(tmp_path):
    path = _log(tmp_path / "flight.mcap", "")
    assert prepare_log_path(path, keep=20) == (None, [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.mcap"]


def test_keep_deletes_only_the_oldest_earlier_logs(tmp_path):
    path = tmp_path / "flight.mcap"
    other = _log(tmp_path / "other-20200101T000000Z.mcap", "not ours")
    notes = _log(tmp_path / "flight-notes.mcap", "not a rotated name")
    for k in range(5):
        _log(path, f"flight {k}", mtime=1_797_000_000.0 + 3600 * k)
        moved, deleted = prepare_log_path(path, keep=3)
        assert moved is not None
        assert len(deleted) == (1 if k >= 3 else 0)      # the fourth and fifth: one each
    left = sorted(p.name for p in tmp_path.glob("flight-2*.mcap"))
    assert len(left) == 3
    assert [(tmp_path / n).read_text() for n in left] == ["flight 2", "flight 3", "flight 4"]
    assert other.exists() and notes.exists()
    # keep 0: all of them stay
    _log(path, "flight 5", mtime=1_797_000_000.0 + 3600 * 5)
    assert prepare_log_path(path, keep=0)[1] == []
    assert len(list(tmp_path.glob("flight-2*.mcap"))) == 4


def test_the_flight_just_moved_aside_survives_a_clock_stepped_back(tmp_path):
    """No RTC battery, no time source yet: the latest flight's last write looks years old."""
    path = tmp_path / "flight.mcap"
    for k in range(3):
        _log(path, f"flight {k}", mtime=1_797_000_000.0 + 3600 * k)       # 2026
        prepare_log_path(path, keep=2)
    _log(path, "flight 3", mtime=1_700_000_000.0)                           # 2023
    moved, deleted = prepare_log_path(path, keep=2)
    assert moved.read_text() == "flight 3" and len(deleted) == 1
    kept = sorted(p.read_text() for p in tmp_path.glob("flight-*.mcap"))
    assert kept == ["flight 2", "flight 3"]


def test_unusable_paths_are_one_message_naming_the_path(tmp_path):
    (tmp_path / "dir.mcap").mkdir()
    with pytest.raises(LogPathError, match=r"log.path '.*dir.mcap': exists and is not a file"):
        prepare_log_path(tmp_path / "dir.mcap", keep=20)
    blocker = _log(tmp_path / "afile", "a file, not a directory")
    with pytest.raises(LogPathError, match=r"log.path '.*afile/logs/flight.mcap': "):
        prepare_log_path(blocker / "logs" / "flight.mcap", keep=20)
