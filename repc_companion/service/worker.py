"""New-controller QP solves in a worker thread, off the control path (Alg. 1 line 19).

The loop hands requests over with ``submit`` (never blocks: a full queue drops the oldest
request, counted) and collects results with ``results`` between cycles; it never waits for a
solve. The solver's C code runs in this thread with its own workspace.

Lockstep SITL (``latency_cycles`` k >= 1, ``loop.solve_latency_cycles``): a request's result
is merged exactly k cycles after the cycle that submitted it, waited for if it is not there
yet, and no request is dropped. The plant waits for the setpoints, so the wait costs wall
time only, and a flight no longer depends on how fast the machine solved (a campaign's
flights were not reproducible: under load the results came cycles later). Never on a
vehicle: there the loop must not wait for a solver.
"""

from __future__ import annotations

import collections
import queue
import threading

_FAILED = object()       # a solve that raised (latency mode: its slot is still filled)


class SolveWorker:
    """See the module docstring. ``wait_s`` bounds one wait in latency mode: a solve that
    takes longer is given up (counted in ``timeouts``) and the flight goes on."""

    def __init__(self, solver, max_queue: int = 2, latency_cycles: int = 0,
                 wait_s: float = 2.0):
        if isinstance(latency_cycles, bool) or not isinstance(latency_cycles, int) \
                or latency_cycles < 0:
            raise ValueError(f"latency_cycles must be an integer >= 0, got {latency_cycles!r}")
        self._solver = solver
        self.latency_cycles = latency_cycles
        self.wait_s = float(wait_s)
        # latency mode: every request is solved (at most the requests of k + 1 cycles wait)
        self._in: queue.Queue = queue.Queue(maxsize=0 if latency_cycles else max_queue)
        self._out: collections.deque = collections.deque(maxlen=64)
        self._cycle = 0
        self._ticket = 0
        self._due: collections.deque = collections.deque()   # (due cycle, ticket), in order
        self._done: dict[int, object] = {}
        self._abandoned: set[int] = set()     # given up after wait_s: dropped when it comes
        self._cond = threading.Condition()
        self.dropped = 0
        self.solved = 0
        self.failed = 0
        self.waits = 0          # latency mode: results not there when due (waited for)
        self.timeouts = 0       # ... and given up after wait_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="repc-solver", daemon=True)
        self._thread.start()

    def warm_up(self, request) -> None:
        """Solve ``request`` once in the caller's thread (before the worker is busy): the
        solver's first call builds its workspace; the result is dropped."""
        try:
            self._solver.solve(request)
        except Exception:  # a warm-up failure is not a flight failure
            pass

    def submit(self, request) -> None:
        if self.latency_cycles:
            self._ticket += 1
            self._due.append((self._cycle + self.latency_cycles, self._ticket))
            self._in.put_nowait((self._ticket, request))
            return
        while True:
            try:
                self._in.put_nowait((0, request))
                return
            except queue.Full:
                try:
                    self._in.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def results(self) -> list:
        """The finished solves to merge now (called once per cycle, after its submits)."""
        if self.latency_cycles:
            return self._due_results()
        out = []
        while self._out:
            out.append(self._out.popleft())
        return out

    def _due_results(self) -> list:
        out = []
        with self._cond:
            while self._due and self._due[0][0] <= self._cycle:
                _, ticket = self._due.popleft()
                if ticket not in self._done:
                    self.waits += 1
                    if not self._cond.wait_for(lambda t=ticket: t in self._done, self.wait_s):
                        self.timeouts += 1
                        self._abandoned.add(ticket)
                        continue
                res = self._done.pop(ticket)
                if res is not _FAILED:
                    out.append(res)
            self._cycle += 1
        return out

    def _run(self):
        while not self._stop.is_set():
            try:
                item = self._in.get(timeout=0.2)
            except queue.Empty:
                continue
            if item is None:
                break
            ticket, req = item
            try:
                res = self._solver.solve(req)
                self.solved += 1
            except Exception:  # a solver crash must not take the worker down
                self.failed += 1
                res = _FAILED
            if self.latency_cycles:
                with self._cond:
                    if ticket in self._abandoned:
                        self._abandoned.discard(ticket)
                    else:
                        self._done[ticket] = res
                        self._cond.notify_all()
            elif res is not _FAILED:
                self._out.append(res)

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        try:
            self._in.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
