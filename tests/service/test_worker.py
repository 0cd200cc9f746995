"""SolveWorker: off the control path in flight (never waits, drops the oldest when full);
in lockstep SITL (latency_cycles k) every result is merged exactly k cycles after its
request, whatever the solve took, so a seeded flight does not depend on the machine's load."""

from __future__ import annotations

import random
import threading
import time

import pytest

from repc_companion.service.worker import SolveWorker


class _Solver:
    """Returns the request back after a seeded random delay; raises on "fail" requests and
    blocks on "block" ones until released."""

    def __init__(self, seed=0, max_delay_s=0.003):
        self.rng = random.Random(seed)
        self.max_delay_s = max_delay_s
        self.release = threading.Event()

    def solve(self, req):
        if req == "block":
            self.release.wait(5.0)
        time.sleep(self.rng.uniform(0.0, self.max_delay_s))
        if req == "fail":
            raise RuntimeError("solver crashed")
        return req


@pytest.mark.parametrize("k", [1, 3])
def test_a_result_is_merged_exactly_k_cycles_after_its_request(k):
    w = SolveWorker(_Solver(seed=k), latency_cycles=k)
    try:
        merged = []
        for cycle in range(40):
            w.submit(("req", cycle))
            if cycle % 7 == 0:
                w.submit(("extra", cycle))          # two requests in one cycle
            merged.append(w.results())
        for cycle, got in enumerate(merged):
            want = [] if cycle < k else [("req", cycle - k)] + (
                [("extra", cycle - k)] if (cycle - k) % 7 == 0 else [])
            assert got == want, cycle
        assert w.dropped == 0 and w.timeouts == 0
    finally:
        w.close()


def test_a_failed_solve_leaves_its_slot_empty():
    w = SolveWorker(_Solver(), latency_cycles=1)
    try:
        w.submit("fail")
        assert w.results() == []
        w.submit("ok")
        assert w.results() == []                     # "fail" was due: nothing to merge
        assert w.results() == ["ok"] and w.failed == 1
    finally:
        w.close()


def test_a_solve_longer_than_wait_s_is_given_up_and_the_rest_stay_aligned():
    solver = _Solver(max_delay_s=0.0)
    w = SolveWorker(solver, latency_cycles=1, wait_s=0.05)
    try:
        w.submit("block")
        assert w.results() == []
        w.submit("next")
        t0 = time.monotonic()
        assert w.results() == []                     # "block" due: waited wait_s, given up
        assert 0.04 <= time.monotonic() - t0 < 1.0 and w.timeouts == 1
        solver.release.set()
        assert w.results() == ["next"]               # the late "block" result is dropped
        w.submit("last")
        w.results()
        assert w.results() == ["last"]
    finally:
        solver.release.set()
        w.close()


def test_in_flight_the_loop_never_waits_and_the_oldest_request_goes_first():
    solver = _Solver(max_delay_s=0.0)
    w = SolveWorker(solver, max_queue=2)
    try:
        w.submit("block")                            # the worker is busy with this one
        time.sleep(0.05)
        for r in ("a", "b", "c"):
            w.submit(r)
        t0 = time.monotonic()
        assert w.results() == [] and time.monotonic() - t0 < 0.01
        assert w.dropped == 1                        # "a" made room for "c"
        solver.release.set()
        deadline = time.monotonic() + 5.0
        got = []
        while len(got) < 3 and time.monotonic() < deadline:
            got += w.results()
            time.sleep(0.005)
        assert got == ["block", "b", "c"]
    finally:
        solver.release.set()
        w.close()


def test_latency_cycles_must_be_a_count():
    with pytest.raises(ValueError, match="latency_cycles must be an integer >= 0, got -1"):
        SolveWorker(_Solver(), latency_cycles=-1)
