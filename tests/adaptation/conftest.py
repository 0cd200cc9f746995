"""Fixtures of the adaptation tests (streams from ``_adapt_streams``)."""

from __future__ import annotations

import pytest
from _adapt_streams import Stream, make_stream


@pytest.fixture(scope="session")
def train_stream() -> Stream:
    return make_stream(6000, seed=1)


@pytest.fixture(scope="session")
def heldout_stream() -> Stream:
    """A different lap of the same path (other phase, other input noise), every 5th point."""
    s = make_stream(6000, seed=2, phase=0.7)
    return Stream(s.zeta[::5], s.rho[::5], s.rho_true[::5])
