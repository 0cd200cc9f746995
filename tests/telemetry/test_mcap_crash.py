"""The flight log survives a crash of its writer: bounded loss, and a reader for the
unfinished file (no summary, a torn or corrupt last record)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.telemetry import schema
from repc_companion.telemetry.mcap_log import FlightLog, LogFile, read_channels

VID = "crashquad"


def _state(t):
    return schema.state_message(t, pos_ned_m=[t, 0, -1], vel_ned_m_s=[1, 0, 0],
                                cov_diag=[1e-4] * 6, vo_quality_pct=50)


def _finished_log(path, n=600, events_every=0, **kw) -> list[float]:
    """A finished log of ``n`` state messages in small chunks (and an event every
    ``events_every`` of them); their times."""
    log = FlightLog(path, VID, flush_period_s=0.0, start=False, **kw)
    times = []
    for i in range(n):
        log.write("state", _state(i * 0.01))
        times.append(i * 0.01)
        if events_every and i % events_every == 0:
            log.write("events", schema.event_message(i * 0.01, kind="note", message=str(i)))
        if i % 50 == 49:          # one chunk per 50 messages: the writer runs in between
            log._flush()
            log._checkpoint(sync=False)
    assert log.close(timeout_s=5.0)
    return times


CRASH = textwrap.dedent("""
    import os, sys, time
    from repc_companion.telemetry import schema
    from repc_companion.telemetry.mcap_log import FlightLog
    log = FlightLog(sys.argv[1], "crashquad", flush_period_s=0.2)
    for i in range(2000):
        log.write("state", schema.state_message(i * 0.01, pos_ned_m=[0, 0, -1],
                  vel_ned_m_s=[0, 0, 0], cov_diag=[1e-4] * 6, vo_quality_pct=50))
        if i % 100 == 99:
            time.sleep(0.01)      # a 100 Hz loop, ten times faster
    deadline = time.monotonic() + 20.0
    while log.flushed < 2000:     # every message written out (within ~flush_period_s)
        assert time.monotonic() < deadline
        time.sleep(0.05)
    print(log.written, log.flushes, flush=True)
    os._exit(9)                   # killed: no close, no summary, no atexit
""")


def test_a_killed_writer_loses_nothing_older_than_the_flush_period(tmp_path):
    path = tmp_path / "killed.mcap"
    out = subprocess.run([sys.executable, "-c", CRASH, str(path)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 9, out.stderr
    written, flushes = map(int, out.stdout.split())
    assert written == 2000 and flushes >= 1
    log = LogFile(path)
    assert log.truncated and log.recovered_messages == 2000
    assert "not finished by its writer" in log.describe() and "2000 messages" in log.describe()
    states = read_channels(path)[f"repc/{VID}/state"]
    assert [s["t_s"] for s in states] == pytest.approx([i * 0.01 for i in range(2000)])


def test_a_finished_log_is_streamed_through_its_index(tmp_path):
    path = tmp_path / "done.mcap"
    times = _finished_log(path)
    log = LogFile(path)
    assert not log.truncated and log.recovered_messages is None and log.describe() == ""
    got = [m.log_time * 1e-9 for _s, _c, m in log.messages([f"repc/{VID}/state"])]
    assert got == pytest.approx(times)
    assert list(log.messages(["repc/other/state"])) == []


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    path = tmp_path_factory.mktemp("cut") / "whole.mcap"
    times = _finished_log(path)
    return path.read_bytes(), times


@settings(max_examples=60, deadline=None)
@given(frac=st.floats(0.05, 0.999))
def test_any_cut_reads_a_prefix_of_the_messages(tmp_path_factory, finished, frac):
    """Cut anywhere after the header: never raises, reads the first k messages exactly, and
    loses at most the chunk that was torn (50 messages) plus what follows the cut."""
    data, times = finished
    cut = int(len(data) * frac)
    path = tmp_path_factory.mktemp("c") / "cut.mcap"
    path.write_bytes(data[:cut])
    log = LogFile(path)
    assert log.truncated and log.stop
    got = [m.log_time * 1e-9 for _s, _c, m in log.messages()]
    assert got == pytest.approx(times[:len(got)])
    assert len(got) >= int(len(times) * frac * 0.8) - 50   # the chunks before the cut


def test_a_corrupt_chunk_ends_the_read_there(tmp_path, finished):
    data, times = finished
    corrupt = bytearray(data)
    at = len(data) // 2
    for i in range(at, at + 64):
        corrupt[i] ^= 0xA5           # garbage in the middle (the chunk CRC catches it)
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(corrupt[: int(len(data) * 0.9)]))
    log = LogFile(path)
    got = [m.log_time * 1e-9 for _s, _c, m in log.messages()]
    assert log.truncated and 0 < len(got) < len(times)
    assert got == pytest.approx(times[:len(got)])


def test_not_an_mcap_file_is_refused(tmp_path):
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"this is a text file, not a flight log\n" * 10)
    with pytest.raises(ValueError, match="no MCAP records"):
        LogFile(path)


def test_bad_flush_periods_are_refused_by_name(tmp_path):
    with pytest.raises(ValueError, match=r"flush_period_s.*-1"):
        FlightLog(tmp_path / "x.mcap", VID, flush_period_s=-1, start=False)
    with pytest.raises(ValueError, match=r"fsync_period_s.*nan"):
        FlightLog(tmp_path / "y.mcap", VID, fsync_period_s=float("nan"), start=False)


def test_the_writer_flushes_and_syncs_on_its_periods(tmp_path):
    import time
    log = FlightLog(tmp_path / "periodic.mcap", VID, flush_period_s=0.1, fsync_period_s=0.3)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            log.write("state", _state(time.monotonic() - t0))
            time.sleep(0.01)
        # ~10 flushes and ~3 fsyncs in a second; loosely, on a loaded host
        assert 3 <= log.flushes <= 12 and 1 <= log.fsyncs <= 4, (log.flushes, log.fsyncs)
        n_flush = log.flushes
        time.sleep(0.4)              # nothing new: no more flushes
        assert log.flushes <= n_flush + 1
    finally:
        assert log.close()
    assert not LogFile(tmp_path / "periodic.mcap").truncated


def test_the_live_log_of_a_running_writer_reads_as_a_growing_prefix(tmp_path):
    import time
    path = tmp_path / "live.mcap"
    log = FlightLog(path, VID, flush_period_s=0.05)
    counts = []
    try:
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 1.5:
            log.write("state", _state(k * 0.01))
            k += 1
            if k % 20 == 0:
                time.sleep(0.01)
            if k % 200 == 0 and log.flushes:
                live = LogFile(path)                  # while the writer appends
                got = [m.log_time for _s, _c, m in live.messages()]
                assert live.truncated and got == sorted(got)
                assert got == [round(i * 0.01 * 1e9) for i in range(len(got))]
                counts.append(len(got))
    finally:
        assert log.close()
    assert len(counts) >= 3 and counts == sorted(counts) and counts[-1] > counts[0]
    assert LogFile(path).recovered_messages is None           # finished now: the index


def test_a_damaged_chunk_of_a_finished_log_loses_that_chunk_only(tmp_path):
    """Bit rot in one chunk (a worn SD card): the chunks around it still read, CRC checked,
    and the log says it is damaged and how much; the index read alone failed on it."""
    from mcap.reader import make_reader

    from repc_companion.report.logs_command import describe

    path = tmp_path / "rot.mcap"
    times = _finished_log(path, events_every=10)
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 10
    bad = chunks[4]
    data = bytearray(path.read_bytes())
    mid = bad.chunk_start_offset + bad.chunk_length // 2
    data[mid:mid + 64] = bytes(b ^ 0xA5 for b in data[mid:mid + 64])
    path.write_bytes(bytes(data))
    log = LogFile(path)
    got = [m["t_s"] for m in read_channels(path)[f"repc/{VID}/state"]]
    lost = [t for t in times if t not in got]
    assert len(lost) == 50 and set(got) <= set(times)          # one chunk of 50 messages
    assert got == sorted(got)
    assert list(log.messages()) and "damaged: 1 of" in log.describe()
    row = describe(path)
    assert row["damaged"].startswith("1 of ") and row["finished"]
