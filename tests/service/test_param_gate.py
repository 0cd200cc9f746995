"""Preflight parameter check (pure): judge_params, the supervisor's gate, refusal, terminal
STOPPED, and the settings that drive them. Deterministic, no I/O."""

from __future__ import annotations

import math
import re

import pytest

from repc_companion.config import ConfigError, build_settings
from repc_companion.service.supervisor import (
    Command,
    ParamCheck,
    Severity,
    State,
    Supervisor,
    SupervisorSettings,
    judge_params,
)

from .test_supervisor import GOOD_PARAMS, FakeAutopilot, Flight

FIX = "set GUID_OPTIONS to 8 (bit 3: thrust as thrust)"


def fresh(**kw) -> Flight:
    """A flight whose parameters have not been judged yet."""
    kw.setdefault("autopilot", "ardupilot")
    kw.setdefault("prestream_s", 0.5)
    return Flight(Supervisor(SupervisorSettings(**kw)), FakeAutopilot())


def gate_commands(f: Flight) -> list[Command]:
    return [c for _t, c in f.ap.sent if c in (Command.SET_MODE_OFFBOARD, Command.ARM)]


# -- judge_params ---------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [8.0, 9.0, 12.0, 8])
def test_ardupilot_guid_options_with_bit_3_passes(value):
    v = judge_params("ardupilot", {"GUID_OPTIONS": value})
    assert v.outcome is ParamCheck.PASSED and v.parameter == "GUID_OPTIONS"
    assert f"GUID_OPTIONS = {int(value)}" in v.message and v.warnings == ()


@pytest.mark.parametrize(("value", "shown", "fix"), [
    (0.0, "0", 8), (1.0, "1", 9), (4.0, "4", 12), (math.nan, "nan", 8), (-1e9, "-1000000000", 8),
])
def test_ardupilot_guid_options_without_bit_3_fails_naming_value_and_fix(value, shown, fix):
    v = judge_params("ardupilot", {"GUID_OPTIONS": value})
    assert v.outcome is ParamCheck.FAILED
    assert f"GUID_OPTIONS = {shown}" in v.message
    assert "climb rate" in v.message
    assert f"set GUID_OPTIONS to {fix} (bit 3: thrust as thrust)" in v.message


def test_px4_offboard_loss_timeout_is_reported_and_warned_above_one_second():
    ok = judge_params("px4", {"COM_OF_LOSS_T": 0.5})
    assert ok.outcome is ParamCheck.PASSED and "COM_OF_LOSS_T = 0.5 s" in ok.message
    assert ok.warnings == ()
    assert judge_params("px4", {"COM_OF_LOSS_T": 1.0}).warnings == ()
    slow = judge_params("px4", {"COM_OF_LOSS_T": 2.5})
    assert slow.outcome is ParamCheck.PASSED
    assert len(slow.warnings) == 1 and "COM_OF_LOSS_T = 2.5 s > 1.0 s" in slow.warnings[0]
    assert judge_params("px4", {"COM_OF_LOSS_T": math.inf}).warnings   # never raises


@pytest.mark.parametrize(("autopilot", "name"), [("ardupilot", "GUID_OPTIONS"),
                                                  ("px4", "COM_OF_LOSS_T")])
def test_no_answer(autopilot, name):
    for values in ({}, {name: None}):
        v = judge_params(autopilot, values)
        assert v.outcome is ParamCheck.NO_ANSWER and v.parameter == name and name in v.message


# -- the gate in the supervisor -------------------------------------------------------------------
def test_pending_check_holds_idle_and_never_requests_the_mode_or_arms():
    f = fresh()
    f.run(20.0)
    assert set(f.states()) == {State.IDLE}
    assert f.ap.sent == [] and f.sup.param_check is ParamCheck.PENDING
    assert not f.sup.param_gate_open
    # Passed: the flight goes on, the verdict reported once.
    f.sup.set_param_check({"GUID_OPTIONS": 8.0})
    f.until(State.DONE)
    ev = [e for e in f.events() if e.kind == "param_check_passed"]
    assert len(ev) == 1 and ev[0].severity is Severity.INFO and "GUID_OPTIONS = 8" in ev[0].message
    assert Command.SET_MODE_OFFBOARD in gate_commands(f) and Command.ARM in gate_commands(f)


def test_failed_check_refuses_names_the_parameter_and_stays_stopped():
    f = fresh(stopped_terminal_s=2.0)
    f.run(0.5)
    f.sup.set_param_check({"GUID_OPTIONS": 0.0})
    d = f.step()
    assert d.state is State.STOPPED
    ev = [e for e in d.events if e.kind == "param_check_failed"]
    assert len(ev) == 1 and ev[0].severity is Severity.ERROR
    assert (ev[0].from_state, ev[0].to_state) == (State.IDLE, State.STOPPED)
    assert "GUID_OPTIONS = 0" in ev[0].message and FIX in ev[0].message
    assert f.sup.stop_reason.startswith("param_check_failed: ") and FIX in f.sup.stop_reason
    assert not f.sup.terminal
    f.run(1.9)
    assert not f.sup.terminal
    f.run(0.2)
    assert f.sup.terminal                       # stopped_terminal_s passed
    f.run(10.0)
    # Landed, disarmed, heartbeat alive: still STOPPED (refused is not "done"), never a command.
    assert set(f.states()) == {State.IDLE, State.STOPPED}
    assert f.ap.sent == []
    # A later verdict does not undo the refusal.
    assert f.sup.set_param_check({"GUID_OPTIONS": 8.0}).outcome is ParamCheck.FAILED
    f.run(1.0)
    assert f.sup.state is State.STOPPED and f.ap.sent == []


def test_no_answer_require_refuses():
    f = fresh()
    f.sup.set_param_check({"GUID_OPTIONS": None})
    f.run(10.0)
    assert set(f.states()) == {State.STOPPED} and f.ap.sent == []
    ev = [e for e in f.events() if e.kind == "param_check_no_answer"]
    assert len(ev) == 1 and ev[0].severity is Severity.ERROR
    assert "GUID_OPTIONS" in ev[0].message and "require" in ev[0].message


def test_no_answer_warn_flies_after_an_error_event():
    f = fresh(param_check="warn")
    f.sup.set_param_check({"GUID_OPTIONS": None})
    f.until(State.DONE)
    ev = [e for e in f.events() if e.kind == "param_check_no_answer"]
    assert len(ev) == 1 and ev[0].severity is Severity.ERROR and ev[0].to_state is None
    assert "flying without it" in ev[0].message


def test_warn_still_refuses_a_wrong_value():
    f = fresh(param_check="warn")
    f.sup.set_param_check({"GUID_OPTIONS": 2.0})
    f.run(5.0)
    assert f.sup.state is State.STOPPED and f.ap.sent == []


def test_off_flies_without_a_check():
    f = fresh(param_check="off")
    assert f.sup.param_gate_open and f.sup.settings.required_params == ()
    f.until(State.DONE)
    assert not [e for e in f.events() if e.kind.startswith("param_")]


def test_px4_warning_is_published_and_the_flight_goes_on():
    f = Flight(Supervisor(SupervisorSettings()), FakeAutopilot())
    f.sup.set_param_check({"COM_OF_LOSS_T": 3.0})
    f.until(State.DONE)
    kinds = [e.kind for e in f.events()]
    assert kinds.count("param_check_passed") == 1 and kinds.count("param_warning") == 1


# -- terminal STOPPED after a loss ----------------------------------------------------------------
def _lose_heartbeat(**kw) -> Flight:
    f = fresh(**kw)
    f.sup.set_param_check(GOOD_PARAMS)
    f.until(State.MISSION)
    f.ap.heartbeat = False
    f.until(State.STOPPED, limit_s=5.0)
    return f


def test_stopped_after_heartbeat_loss_becomes_terminal_after_the_configured_time():
    f = _lose_heartbeat(stopped_terminal_s=1.0)
    assert f.sup.stop_reason.startswith("heartbeat_lost: ")
    f.run(0.9)
    assert not f.sup.terminal
    f.run(0.2)
    assert f.sup.terminal and f.sup.state is State.STOPPED


def test_stopped_is_never_terminal_by_default():
    f = _lose_heartbeat()
    assert f.sup.settings.stopped_terminal_s == math.inf
    f.run(60.0, dt=0.1)
    assert f.sup.state is State.STOPPED and not f.sup.terminal


def test_done_is_terminal():
    f = fresh()
    f.sup.set_param_check(GOOD_PARAMS)
    f.until(State.DONE)
    assert f.sup.terminal and f.sup.stop_reason.startswith("mission_complete: ")


# -- settings -------------------------------------------------------------------------------------
@pytest.mark.parametrize(("kw", "message"), [
    ({"param_check": "maybe"}, "param_check: must be one of ['require', 'warn', 'off'], "
                               "got 'maybe'"),
    ({"param_retries": -1}, "param_retries: must be an integer >= 0, got -1"),
    ({"param_timeout_s": 0}, "param_timeout_s: must be a finite number > 0, got 0"),
    ({"stopped_terminal_s": math.nan}, "stopped_terminal_s: must be a number > 0 (inf "
                                       "allowed), got nan"),
    ({"heartbeat_clock": "sim"}, "heartbeat_clock: must be one of ['wall', 'autopilot'], "
                                 "got 'sim'"),
])
def test_settings_validation(kw, message):
    with pytest.raises(ValueError, match="^" + re.escape("SupervisorSettings." + message) + "$"):
        SupervisorSettings(**kw)


def test_config_defaults_and_errors_name_the_field():
    s = build_settings({}).supervisor
    assert s.param_check == "require" and s.required_params == ("COM_OF_LOSS_T",)
    assert s.heartbeat_clock == "wall" and s.stopped_terminal_s == math.inf
    a = build_settings({"supervisor": {"autopilot": "ardupilot", "prestream_s": 0.5}})
    assert a.supervisor.required_params == ("GUID_OPTIONS",)
    with pytest.raises(ConfigError, match=r"^supervisor\.param_check: must be one of .*'sure'$"):
        build_settings({"supervisor": {"param_check": "sure"}})
    with pytest.raises(ConfigError, match=r"^supervisor\.heartbeat_clock: 'autopilot' needs "
                                          r"loop\.trigger 'state', got loop\.trigger "
                                          r"'deadline'$"):
        build_settings({"supervisor": {"heartbeat_clock": "autopilot"},
                        "loop": {"trigger": "deadline"}})
    ok = build_settings({"supervisor": {"heartbeat_clock": "autopilot"},
                         "loop": {"trigger": "state"}})
    assert ok.supervisor.heartbeat_clock == "autopilot"
