"""loop.trigger: state -- the wait for the next sample (``CompanionApp._wait_state``): a
sample wakes the loop at once, a sample that came during the previous cycle is not lost, and
without samples the fallback time ends the wait (so supervision continues)."""

from __future__ import annotations

import asyncio
import time

from repc_companion.service.app import CompanionApp


def _bare_app() -> CompanionApp:
    app = CompanionApp.__new__(CompanionApp)      # only the trigger state, no sockets
    app._state_new = False
    app._wake = None
    app._cycle_here = False
    app._cycles_here = 0
    app._cycle_error = None
    app._state_pending = False
    app.stale_skipped = 0
    return app


def test_a_sample_wakes_the_wait_before_the_fallback():
    app = _bare_app()

    async def main():
        loop = asyncio.get_running_loop()
        loop.call_later(0.01, app._on_state)
        t0 = time.monotonic()
        arrived = await app._wait_state(t0 + 5.0)
        return arrived, time.monotonic() - t0

    arrived, waited_s = asyncio.run(main())
    assert arrived == "pending"
    assert waited_s < 5.0                     # woken by the sample, not by the fallback
    assert app._wake is None and app._state_new is False


def test_a_sample_during_the_cycle_is_taken_without_waiting():
    app = _bare_app()
    app._on_state()                           # arrived while no one was waiting

    async def main():
        return await app._wait_state(time.monotonic() + 5.0)

    assert asyncio.run(main()) == "pending"
    assert app._state_new is False


def test_without_samples_the_fallback_ends_the_wait_and_leaves_no_timer():
    app = _bare_app()

    async def main():
        t0 = time.monotonic()
        arrived = await app._wait_state(t0 + 0.02)
        # The timer was cancelled or fired: nothing is scheduled for the loop afterwards.
        pending = [h for h in asyncio.get_running_loop()._scheduled if not h.cancelled()]
        return arrived, time.monotonic() - t0, pending

    arrived, waited_s, pending = asyncio.run(main())
    assert arrived == "timeout"
    assert waited_s >= 0.015
    assert pending == []
    app._on_state()                           # a late sample after the fallback: kept
    assert app._state_new is True


def test_in_the_flight_loop_the_sample_runs_its_cycle_in_the_listener():
    """While the loop runs (``_cycle_here``) the listener runs the cycle at once, marked as
    triggered by the sample, and the wait then returns without a second cycle to run."""
    app = _bare_app()
    app._cycle_here = True
    ran = []
    app._one_cycle = lambda deadline, arrival=False: ran.append((deadline, arrival))

    def datagram():          # one reader wake-up with one sample, as the link does it
        app._on_state()
        app._on_read_done()

    async def main():
        asyncio.get_running_loop().call_later(0.01, datagram)
        return await app._wait_state(time.monotonic() + 5.0)

    assert asyncio.run(main()) == "ran"
    assert ran == [(None, True)]
    assert app._state_new is False and app._cycles_here == 0


def test_samples_queued_in_one_wake_up_run_one_cycle_for_the_newest():
    """A burst (the source caught up after a stall) is not flown sample by sample: the reader
    drains the socket, then one cycle runs for the newest; the superseded ones are counted."""
    app = _bare_app()
    app._cycle_here = True
    ran = []
    app._one_cycle = lambda deadline, arrival=False: ran.append(arrival)
    for _ in range(5):
        app._on_state()
    app._on_read_done()
    assert ran == [True] and app.stale_skipped == 4
    app._on_read_done()                    # a wake-up without a sample: no cycle
    assert ran == [True]


def test_an_exception_of_a_listener_cycle_is_raised_by_the_loop():
    """A bug in the cycle must stop the daemon (systemd restarts it), not vanish in the link's
    listener guard; the sample after it runs no further cycle."""
    app = _bare_app()
    app._cycle_here = True
    calls = []

    def broken(deadline, arrival=False):
        calls.append(arrival)
        raise ZeroDivisionError("bug in the cycle")

    app._one_cycle = broken
    app._on_state()
    app._on_read_done()
    app._on_state()
    app._on_read_done()

    async def main():
        return await app._wait_state(time.monotonic() + 5.0)

    try:
        asyncio.run(main())
    except ZeroDivisionError as exc:
        assert "bug in the cycle" in str(exc)
    else:
        raise AssertionError("the cycle's exception was swallowed")
    assert calls == [True]
