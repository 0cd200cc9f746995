"""loop.realtime_priority: the loop's thread asks for SCHED_FIFO; a refusal is an event, not
a crash; 0 leaves the scheduling alone; an out-of-range value is a config error naming it."""

from __future__ import annotations

import os

import pytest

from repc_companion.config import ConfigError, build_settings
from repc_companion.service.app import CompanionApp


def _bare_app():
    app = CompanionApp.__new__(CompanionApp)
    app._t_ap = 0.0
    app.events = []
    app._event = lambda t, kind, message, severity="info", data=None: app.events.append(
        (kind, severity, message))
    return app


def test_refused_fifo_is_reported_and_the_loop_goes_on(monkeypatch):
    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    app = _bare_app()
    app._set_realtime(20)
    assert [e[:2] for e in app.events] == [("realtime_unavailable", "warning")]
    assert "loop.realtime_priority 20" in app.events[0][2]


def test_granted_fifo_is_reported(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler",
                        lambda pid, policy, param: calls.append((pid, policy,
                                                                 param.sched_priority)))
    app = _bare_app()
    app._set_realtime(20)
    assert calls == [(0, os.SCHED_FIFO, 20)]          # this thread only (pid 0)
    assert app.events[0][0] == "realtime"


def test_zero_leaves_the_scheduling_alone(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler",
                        lambda *a: pytest.fail("must not touch the scheduling"))
    app = _bare_app()
    app._set_realtime(0)
    assert app.events == []


@pytest.mark.parametrize("bad", [-1, 100, "high"])
def test_out_of_range_priority_is_a_config_error_naming_the_field(bad):
    with pytest.raises(ConfigError, match=r"loop\.realtime_priority"):
        build_settings({"loop": {"realtime_priority": bad}})
