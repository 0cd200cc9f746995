"""Fixtures of the plant tests."""

import pytest
from repc_sim.scenario import load_scenario

from ._companion import LockstepSession, RawPlant


@pytest.fixture
def session_factory():
    """Build LockstepSessions (scenario name or object); all are closed at teardown."""
    made = []

    def make(scenario="hover", **kwargs):
        scn = load_scenario(scenario) if isinstance(scenario, str) else scenario
        s = LockstepSession(scn, **kwargs)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


@pytest.fixture
def raw_plant():
    """Build RawPlants (raw-datagram in-process plants); all are closed at teardown."""
    made = []

    def make(*args, **kwargs):
        p = RawPlant(*args, **kwargs)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()
