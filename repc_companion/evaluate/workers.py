"""The campaign's worker processes: a process pool whose workers each lead a session of
their own, with their flight's daemon and plant in it, so that a terminal's Ctrl-C reaches
only the main process, which stops every session (SIGTERM, SIGKILL after ``STOP_GRACE_S``); a
worker whose parent dies (Linux: PR_SET_PDEATHSIG) stops its session and exits; a flight
being stopped unwinds (its processes stopped, its temporary directory removed) first."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

#: Wall seconds a stopped worker's flight gets to exit on SIGTERM before SIGKILL.
STOP_GRACE_S = 5.0


def _set_parent_death_signal(signum: int) -> None:
    """Linux: the kernel sends ``signum`` to this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signum), 0, 0, 0)


class _Stop(BaseException):
    """Raised in a worker flying when it is told to stop (no ``except Exception`` on the way
    swallows it): the flight unwinds, its processes stopped and its temporary directory
    removed, then the worker exits (:func:`_fly`)."""


_flying = False


def _stop_session(signum, _frame) -> None:
    """A worker's SIGTERM (from the main process, the pool, or its parent's death): the
    flight's daemon and plant (in the worker's session) get it too, then the worker exits,
    after unwinding the flight if it is flying one."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if os.getpgrp() == os.getpid():               # never the parent's group
        with contextlib.suppress(OSError):
            os.killpg(os.getpid(), signal.SIGTERM)
    if _flying:
        raise _Stop(signum)
    os._exit(128 + signum)


def _fly(execute_fn, job) -> dict:
    """``execute_fn(job)`` in a worker (see :class:`_Stop`); both picklable."""
    global _flying
    try:
        _flying = True
        return execute_fn(job)
    except _Stop as stop:
        os._exit(128 + stop.args[0])
    finally:
        _flying = False


def _worker_init(parent_pid: int, pids) -> None:
    """Each worker: a session of its own (a terminal's signals reach only the main process;
    the flight's processes, started from here, are in it), SIGTERM stops the session, the
    parent's death sends SIGTERM; then its PID to the main process (``pids``, a queue)."""
    with contextlib.suppress(OSError):
        os.setsid()
    if hasattr(signal, "pthread_sigmask"):
        # started with SIGINT blocked (Workers.submit): a Ctrl-C pending since is dropped
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, _stop_session)
    _set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent_pid:                # the parent died before that
        _stop_session(signal.SIGTERM, None)
    pids.put(os.getpid())


@contextlib.contextmanager
def _sigint_blocked():
    """SIGINT blocked in this thread (a worker spawned meanwhile starts with it blocked, so
    a Ctrl-C before it leads its own session cannot reach it); a pending one comes after."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def _sigint_ignored():
    """No KeyboardInterrupt while the workers are being stopped (a second Ctrl-C)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _killpg(pgid: int, signum: int) -> bool:
    """Signal a process group; False when it has no process left."""
    try:
        os.killpg(pgid, signum)
    except ProcessLookupError:
        return False
    except PermissionError:         # not ours (the group's ID reused): leave it alone
        return False
    return True


def _group_alive(pgid: int) -> bool:
    """Whether a process group has a process that is not a zombie (an orphaned daemon that
    exited stays one where PID 1 does not reap; a signal to it "succeeds")."""
    proc = Path("/proc")
    if not proc.is_dir():
        return _killpg(pgid, 0)
    for d in os.listdir(proc):
        if not d.isdigit():
            continue
        try:
            stat = (proc / d / "stat").read_text()
        except OSError:
            continue
        state, _ppid, pgrp = stat[stat.rindex(")") + 2:].split()[:3]
        if int(pgrp) == pgid and state not in "ZX":
            return True
    return False


class Workers:
    """The process pool, with the sessions of its workers (their PIDs) to stop them by."""

    def __init__(self, jobs: int):
        self.jobs = jobs
        self._start()

    def _start(self) -> None:
        ctx = get_context("spawn")
        self._pid_queue = ctx.SimpleQueue()
        self.pids: set[int] = set()
        self.ex = ProcessPoolExecutor(max_workers=self.jobs, mp_context=ctx,
                                      initializer=_worker_init,
                                      initargs=(os.getpid(), self._pid_queue))

    def submit(self, fn, job):
        with _sigint_blocked():             # a worker spawned here starts with it blocked
            return self.ex.submit(_fly, fn, job)

    def _collect_pids(self) -> None:
        with contextlib.suppress(OSError, EOFError):
            while not self._pid_queue.empty():
                self.pids.add(self._pid_queue.get())

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        """Stop every worker and its flight: SIGTERM to each session (the worker, the daemon
        and the plant), SIGKILL to what is left after ``grace_s``; the pool shut down."""
        with _sigint_ignored():
            shut = threading.Thread(target=self.ex.shutdown,
                                    kwargs={"wait": True, "cancel_futures": True}, daemon=True)
            shut.start()
            signalled: set[int] = set()
            deadline = time.monotonic() + grace_s
            while True:
                self._collect_pids()        # a worker still starting reports in meanwhile
                for pid in self.pids - signalled:
                    _killpg(pid, signal.SIGTERM)
                    signalled.add(pid)
                alive = [p for p in self.pids if _group_alive(p)]
                if not alive and not shut.is_alive():
                    break
                if time.monotonic() > deadline:
                    for p in alive:
                        _killpg(p, signal.SIGKILL)
                    break
                time.sleep(0.05)
            shut.join(grace_s)
            self._pid_queue.close()

    def restart(self) -> None:
        self.stop()
        self._start()

    def close(self) -> None:
        self.ex.shutdown(wait=True)
        self._pid_queue.close()
