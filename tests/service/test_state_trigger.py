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
    assert arrived is True
    assert waited_s < 5.0                     # woken by the sample, not by the fallback
    assert app._wake is None and app._state_new is False


def test_a_sample_during_the_cycle_is_taken_without_waiting():
    app = _bare_app()
    app._on_state()                           # arrived while no one was waiting

    async def main():
        return await app._wait_state(time.monotonic() + 5.0)

    assert asyncio.run(main()) is True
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
    assert arrived is False
    assert waited_s >= 0.015
    assert pending == []
    app._on_state()                           # a late sample after the fallback: kept
    assert app._state_new is True
