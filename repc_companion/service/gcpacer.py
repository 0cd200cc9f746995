"""Garbage collection off the latency path (the daemon's loop, DESIGN.md section 4).

CPython's cyclic collector runs when allocations cross a threshold, i.e. at an arbitrary
point of a cycle: a young-generation pass costs tens of microseconds, an old one milliseconds,
between the state sample and the setpoint. While the loop flies, ``GcPacer`` disables the
automatic collector, freezes what start-up allocated (never scanned again), and collects
explicitly after each setpoint is sent: the young generation every cycle, the middle one every
``middle_every`` cycles and everything every ``full_every`` cycles, so memory stays bounded
(objects freed by reference counting never reach the collector; only reference cycles wait
for the next pass).
"""

from __future__ import annotations

import gc
import time


class GcPacer:
    def __init__(self, middle_every: int = 100, full_every: int = 6000):
        if middle_every < 1 or full_every < 1:
            raise ValueError(f"collection periods must be >= 1 cycle, got {middle_every}, "
                             f"{full_every}")
        self.middle_every = middle_every
        self.full_every = full_every
        self.cycles = 0
        self.collected = 0     # unreachable objects found by the paced passes
        self.max_pass_ms = [0.0, 0.0, 0.0]   # the longest pass per generation
        self._was_enabled = None

    def start(self) -> None:
        """Collect once, freeze the survivors (start-up state) and disable the automatic
        collector."""
        if self._was_enabled is not None:
            return
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()

    def after_send(self) -> None:
        """One paced pass (call after the setpoint is out)."""
        if self._was_enabled is None:
            return
        self.cycles += 1
        gen = (2 if self.cycles % self.full_every == 0 else
               1 if self.cycles % self.middle_every == 0 else 0)
        t0 = time.perf_counter()
        self.collected += gc.collect(gen)
        ms = (time.perf_counter() - t0) * 1e3
        if ms > self.max_pass_ms[gen]:
            self.max_pass_ms[gen] = ms

    def stop(self) -> None:
        """Give collection back to CPython (shutdown, tests)."""
        if self._was_enabled is None:
            return
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()
        self._was_enabled = None
