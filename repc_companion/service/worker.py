"""New-controller QP solves in a worker thread, off the control path (Alg. 1 line 19).

The loop hands requests over with ``submit`` (never blocks: a full queue drops the oldest
request, counted) and collects results with ``results`` between cycles; it never waits for a
solve. The solver's C code runs in this thread with its own workspace.
"""

from __future__ import annotations

import collections
import queue
import threading


class SolveWorker:
    def __init__(self, solver, max_queue: int = 2):
        self._solver = solver
        self._in: queue.Queue = queue.Queue(maxsize=max_queue)
        self._out: collections.deque = collections.deque(maxlen=64)
        self.dropped = 0
        self.solved = 0
        self.failed = 0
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
        while True:
            try:
                self._in.put_nowait(request)
                return
            except queue.Full:
                try:
                    self._in.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def results(self) -> list:
        out = []
        while self._out:
            out.append(self._out.popleft())
        return out

    def _run(self):
        while not self._stop.is_set():
            try:
                req = self._in.get(timeout=0.2)
            except queue.Empty:
                continue
            if req is None:
                break
            try:
                res = self._solver.solve(req)
            except Exception:  # a solver crash must not take the worker down
                self.failed += 1
                continue
            self.solved += 1
            self._out.append(res)

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        try:
            self._in.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
