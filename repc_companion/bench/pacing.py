"""Deadline pacing for benchmarks: each timed call starts right after a sleep to the next
deadline, as in the 100 Hz loop (work after a sleep runs 2-8x slower on small VMs)."""

from __future__ import annotations

import time

import numpy as np

WARMUP_CALLS = 20


class Pacer:
    """Sleeps until the next deadline of a ``period_s`` grid (monotonic clock); after an
    overrun the grid restarts one period from now, so every call still follows a sleep.
    ``paced=False`` makes ``wait`` a no-op (the tight loop)."""

    def __init__(self, paced: bool = True, period_s: float = 0.01):
        self.paced = paced
        self.period = period_s
        self.next = time.perf_counter() + period_s

    def wait(self) -> None:
        if not self.paced:
            return
        now = time.perf_counter()
        if self.next <= now:
            self.next = now + self.period
        time.sleep(max(0.0, self.next - time.perf_counter()))
        self.next += self.period


def time_calls(fn, n: int, paced: bool, before=None, after=None,
               period_s: float = 0.01) -> np.ndarray:
    """Durations (us) of ``n`` calls of ``fn`` after ``WARMUP_CALLS`` untimed ones;
    ``before``/``after`` run untimed around each (``before`` ahead of the pacing sleep). When
    ``fn`` returns a float it is the end of the timed part (a ``time.perf_counter`` taken
    inside)."""
    for _ in range(WARMUP_CALLS):
        if before is not None:
            before()
        fn()
        if after is not None:
            after()
    pacer = Pacer(paced, period_s)
    out = np.empty(n)
    for i in range(n):
        if before is not None:
            before()
        pacer.wait()
        t0 = time.perf_counter()
        end = fn()
        t1 = time.perf_counter()
        out[i] = (end if type(end) is float else t1) - t0
        if after is not None:
            after()
    return out * 1e6
