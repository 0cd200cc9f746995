"""The control loop's quiet window: helper threads stay off the GIL while a cycle may run.

The telemetry publisher, the flight log and the experience-database saver run Python in
their own threads (JSON encoding, MCAP writing): a few milliseconds per control period.
CPython runs one thread at a time, and a thread that wants the interpreter back after a
system call (the cycle's ``recvfrom`` and ``sendto``) waits for the one holding it for up to
the switch interval, whatever its scheduling priority. So the helpers' work is kept inside
the window between a setpoint going out and shortly before the next state sample is due:

* the loop calls :meth:`QuietWindow.open_until` right after the send, with the time the
  helpers must stop starting new items (the next sample's expected arrival minus a guard);
* a helper calls :meth:`QuietWindow.wait` before each item: it returns at once inside the
  window, else blocks until the next ``open_until``, at most ``max_wait_s`` (a late or
  stalled state source never starves telemetry or the log).

Pure threading; the helpers only see an object with ``wait()`` (they import nothing of it).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class QuietWindow:
    """See the module docstring. ``clock``: monotonic seconds (the loop's clock)."""

    def __init__(self, max_wait_s: float = 0.005, clock: Callable[[], float] = time.monotonic):
        if not max_wait_s > 0.0:
            raise ValueError(f"max_wait_s must be > 0, got {max_wait_s}")
        self.max_wait_s = float(max_wait_s)
        self._clock = clock
        self._until = float("inf")       # open until opened with a limit the first time
        self._opened = threading.Event()
        self._opened.set()
        self.waits = 0                   # helper items that waited for the window
        self.timeouts = 0                # ... and went ahead after max_wait_s

    def open_until(self, t_close_s: float) -> None:
        """Open the window now, until ``t_close_s`` (the clock's seconds)."""
        self._until = float(t_close_s)
        self._opened.set()

    def open(self) -> None:
        """Open without a limit (the loop stops, or runs without a state trigger)."""
        self.open_until(float("inf"))

    def wait(self) -> None:
        """In a helper thread, before an item: return inside the window, else wait for the
        next opening (at most ``max_wait_s``)."""
        until = self._until
        if self._clock() < until:
            return
        self._opened.clear()
        if self._until != until:      # reopened between the check and the clear
            return
        self.waits += 1
        if not self._opened.wait(self.max_wait_s):
            self.timeouts += 1
