"""Deadline pacing for benchmarks: each timed call starts right after a sleep to the next
deadline, as in the 100 Hz loop (work after a sleep runs 2-8x slower on small VMs)."""

from __future__ import annotations

import time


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
