"""The command's pure parts (no Zenoh, no terminal): the screen size, the queries asked of
each daemon run, the session's open bounded in time and given up cleanly."""

from __future__ import annotations

import os
import threading
import time

from repc_companion.monitor.command import _Queries, open_session, screen_size
from repc_companion.monitor.view import fold

from .test_view_render import flown


def test_screen_size_follows_the_terminal_unless_a_width_is_given():
    def term(size):
        return lambda fallback: os.terminal_size(size)

    assert screen_size(None, True, term((60, 20))) == (60, 20)
    assert screen_size(None, True, term((132, 50))) == (132, 50)    # asked again each time
    assert screen_size(100, True, term((60, 20))) == (100, 20)
    assert screen_size(None, False, term((80, 24))) == (80, None)  # a pipe: no height


class _Thread:
    def is_alive(self):
        return False


class _FakeSub:
    def __init__(self):
        self.asked = []

    def query_snapshot_async(self, timeout_s):
        self.asked.append("snapshot")
        return _Thread()

    def query_events_async(self, timeout_s):
        self.asked.append("events")
        return _Thread()


def test_snapshot_and_events_are_asked_again_of_a_new_daemon_run():
    sub, st = _FakeSub(), flown(3)
    q = _Queries(sub, 10.0, 0.0)
    assert sub.asked == ["snapshot"]                     # at start
    q.update(st, 0.5)
    assert sub.asked == ["snapshot", "events"]           # found: what it said before
    q.update(st, 5.0)                                    # db known: nothing more
    assert sub.asked == ["snapshot", "events"]
    fold(st, ("alive", False, 6.0))
    q.update(st, 6.0)
    fold(st, ("alive", True, 7.0))
    q.update(st, 7.0)                                    # at once, not after 1 s
    assert sub.asked == ["snapshot", "events", "events", "snapshot"]
    q.update(st, 7.5)
    q.update(st, 8.1)                                    # no snapshot yet: again at 1 Hz
    assert sub.asked[-1] == "snapshot" and len(sub.asked) == 5


class _Opens:
    """A subscriber whose open() fails ``fails`` times, then blocks until ``release`` (or
    succeeds at once when ``block`` is False)."""

    def __init__(self, fails=0, block=True):
        self.fails, self.block = fails, block
        self.release = threading.Event()
        self.opens = self.closes = 0

    def open(self):
        self.opens += 1
        if self.opens <= self.fails:
            raise RuntimeError(f"refused {self.opens}")
        if self.block:
            assert self.release.wait(10.0)
        return self

    def close(self):
        self.closes += 1


def test_open_gives_up_at_the_deadline_and_closes_a_session_that_opens_later():
    sub = _Opens()
    t0 = time.monotonic()
    why = open_session(sub, t0 + 0.3, threading.Event())
    assert 0.3 <= time.monotonic() - t0 < 2.0
    assert "did not open in time" in why and "\n" not in why
    sub.release.set()                                 # the handshake completes after all
    deadline = time.monotonic() + 5.0
    while sub.closes == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sub.closes == 1


def test_open_retries_a_refused_session_until_it_opens_or_says_why():
    sub = _Opens(fails=2, block=False)
    assert open_session(sub, time.monotonic() + 5.0, threading.Event()) is None
    assert sub.opens == 3 and sub.closes == 0          # open: the caller owns it
    sub = _Opens(fails=100, block=False)
    t0 = time.monotonic()
    why = open_session(sub, t0 + 0.8, threading.Event())
    assert why.startswith("refused ") and time.monotonic() - t0 < 2.0


def test_open_stops_at_once_when_asked():
    sub, stop = _Opens(), threading.Event()
    threading.Timer(0.2, stop.set).start()
    t0 = time.monotonic()
    assert open_session(sub, t0 + 10.0, stop) == ""
    assert time.monotonic() - t0 < 1.0
    sub.release.set()
