"""GcPacer: no automatic collection while flying, bounded garbage through the paced passes,
and collection handed back afterwards."""

from __future__ import annotations

import gc
import weakref

import pytest

from repc_companion.service.gcpacer import GcPacer


class _Node:
    pass


def _cycle_garbage():
    """A reference cycle that only the cyclic collector frees; a weak reference to it."""
    a, b = _Node(), _Node()
    a.other, b.other = b, a
    return weakref.ref(a)


def test_flying_disables_the_automatic_collector_and_stop_restores_it():
    assert gc.isenabled()
    p = GcPacer()
    p.start()
    try:
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
    finally:
        p.stop()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_cycles_left_between_sends_are_freed_by_the_paced_pass():
    p = GcPacer(middle_every=3, full_every=5)
    p.start()
    try:
        refs = [_cycle_garbage() for _ in range(50)]
        assert all(r() is not None for r in refs)      # nothing collected automatically
        p.after_send()
        assert all(r() is None for r in refs)
        assert p.collected >= 100
        # garbage that survived into an older generation is freed by the middle/full passes
        for _ in range(5):
            p.after_send()
        assert p.cycles == 6
    finally:
        p.stop()


def test_bad_periods_are_refused():
    with pytest.raises(ValueError, match="collection periods"):
        GcPacer(middle_every=0)
