"""Fixtures of the adaptation tests (streams from ``_adapt_streams``)."""

from __future__ import annotations

import os

import pytest

from repc_companion.adaptation import kernels
from repc_companion.bench.adaptation import blas_threads

from ._adapt_streams import Stream, make_stream


@pytest.fixture(scope="module", autouse=True)
def _single_threaded_blas():
    """One OpenBLAS thread while these modules run, restored afterwards.

    On the shared 2-core machine a threaded BLAS-2 call (the ISSGPR Gram update) waits for a
    descheduled helper thread: measured 8-10 ms instead of 4-12 us per call. Correctness does
    not depend on it; the run time of these tests does.
    """
    with blas_threads(1):
        yield


@pytest.fixture(scope="session")
def train_stream() -> Stream:
    return make_stream(6000, seed=1)


@pytest.fixture(scope="session")
def heldout_stream() -> Stream:
    """A different lap of the same path (other phase, other input noise), every 5th point."""
    s = make_stream(6000, seed=2, phase=0.7)
    return Stream(s.zeta[::5], s.rho[::5], s.rho_true[::5])


@pytest.fixture(scope="module", params=["c", "numpy"])
def learner_impl(request):
    """Runs a module's tests once per implementation of the learner step (``impl="auto"``
    resolves to it through ``REPC_ADAPTATION_KERNELS``); the compiled one is skipped when it
    is not built."""
    if request.param == "c" and kernels.why_not_compiled():
        pytest.skip(f"compiled kernels unavailable: {kernels.why_not_compiled()}")
    old = os.environ.get(kernels.ENV_VAR)
    os.environ[kernels.ENV_VAR] = "auto" if request.param == "c" else "numpy"
    yield request.param
    if old is None:
        del os.environ[kernels.ENV_VAR]
    else:
        os.environ[kernels.ENV_VAR] = old
