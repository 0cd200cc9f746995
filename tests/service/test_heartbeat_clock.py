"""Heartbeat age on the autopilot clock (supervisor.heartbeat_clock: autopilot, the lockstep
demo) vs the wall clock (a vehicle): CompanionApp's measurement with a stub link. A starved
lockstep plant (simulated time crawling) keeps a young heartbeat; a dead one ages it at wall
rate, so its loss is still detected within heartbeat_timeout_s."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from repc_companion.link import codec
from repc_companion.link.connection import Slot
from repc_companion.service.app import CompanionApp


class StubLink:
    def __init__(self):
        self.marker: Slot | None = None

    def latest(self, cls):
        return self.marker if cls is codec.LocalPositionNed else None

    def sample(self, t_sim_s: float, t_rx_s: float) -> None:
        ms = round(t_sim_s * 1000)
        value = codec.LocalPositionNed(ms, ms * 1000, np.zeros(3), np.zeros(3), 1, 1)
        self.marker = Slot(value, t_rx_s, 0)


def app(clock: str) -> CompanionApp:
    a = object.__new__(CompanionApp)      # only the heartbeat bookkeeping is exercised
    a.s = SimpleNamespace(supervisor=SimpleNamespace(heartbeat_clock=clock))
    a.conn = StubLink()
    a.source = SimpleNamespace(marker=codec.LocalPositionNed)
    a._hb_t_ap = None
    return a


def age(a: CompanionApp, hb, t_start: float):
    """The heartbeat age as a cycle asks it: with that cycle's newest state sample."""
    return a._heartbeat_age(hb, a.conn.latest(a.source.marker), t_start)


def starved_flight(a: CompanionApp, wall_per_step_s: float):
    """Lockstep: one step (0.01 s simulated) per ``wall_per_step_s``; the plant's heartbeat
    every 100 steps, in the datagram before the step's state. Returns the heartbeat slot and
    the wall time of the last sample."""
    hb = None
    wall = 100.0
    for k in range(151):
        if k % 100 == 0:
            a._on_heartbeat(None, wall)
            hb = Slot(None, wall, 0)
        a.conn.sample(k * 0.01, wall)
        if k < 150:
            wall += wall_per_step_s
    return hb, wall


def test_autopilot_clock_a_starved_plant_keeps_the_heartbeat_young():
    a = app("autopilot")
    hb, wall = starved_flight(a, 0.05)     # 5x slower than real time: 5 s wall since the beat
    assert wall - hb.t_rx_s == pytest.approx(2.5)
    # 0.5 s simulated since the beat, less the wall time of one step: the beat is dated by the
    # sample before it plus the wall time since that sample (0.99 + 0.05).
    assert age(a, hb, wall) == pytest.approx(0.5 - (0.05 - 0.01), abs=1e-6)
    # Then the plant dies: the age grows at wall rate from the last sample.
    assert age(a, hb, wall + 3.0) == pytest.approx(3.46, abs=1e-6)


def test_wall_clock_is_what_a_vehicle_uses():
    a = app("wall")
    hb, wall = starved_flight(a, 0.05)
    assert age(a, hb, wall) == pytest.approx(2.5)
    assert age(a, None, wall) is None


def test_autopilot_clock_falls_back_to_the_wall_before_any_state():
    a = app("autopilot")
    a._on_heartbeat(None, 10.0)              # heartbeat before any state sample
    assert a._hb_t_ap is None
    assert age(a, Slot(None, 10.0, 0), 12.0) == pytest.approx(2.0)
