"""Supervisor state machine: every transition, failsafe timing, command retries, events."""

from __future__ import annotations

import ast
import dataclasses
import itertools
import pathlib
import re
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.service import supervisor as sv
from repc_companion.service.supervisor import (
    Command,
    ControllerStatus,
    Decision,
    Setpoint,
    Severity,
    State,
    Supervisor,
    SupervisorInputs,
    SupervisorSettings,
)

DT = 0.01
TAKEOFF_S = 2.0  # fake mission: takeoff segment length (mission clock)
MISSION_S = 5.0  # fake mission: total length


@dataclass
class FakeAutopilot:
    """Answers commands immediately (ack next cycle); lands 1 s after LAND."""

    offboard: bool = False
    armed: bool = False
    landed: bool = True
    heartbeat: bool = True
    state_stream: bool = True
    refuse: set[Command] = field(default_factory=set)
    ignore: set[Command] = field(default_factory=set)
    auto_disarm: bool = False
    t_heartbeat: float = 0.0
    t_state: float | None = None
    t_land: float | None = None
    acks: set[Command] = field(default_factory=set)
    rejects: set[Command] = field(default_factory=set)
    sent: list[tuple[float, Command]] = field(default_factory=list)

    def tick(self, now: float) -> None:
        if self.heartbeat:
            self.t_heartbeat = now
        if self.state_stream:
            self.t_state = now
        if self.t_land is not None and now - self.t_land >= 1.0:
            self.landed = True
            if self.auto_disarm:
                self.armed = False

    def inputs(self, now: float, last: Decision | None, **override) -> SupervisorInputs:
        mission_t = None if last is None else last.mission_t_s
        if self.armed and mission_t is not None and mission_t > 0.3 and self.t_land is None:
            self.landed = False
        values = dict(
            heartbeat_age_s=now - self.t_heartbeat,
            in_offboard_mode=self.offboard,
            armed=self.armed,
            landed=self.landed,
            state_age_s=None if self.t_state is None else now - self.t_state,
            takeoff_complete=mission_t is not None and mission_t >= TAKEOFF_S,
            mission_finished=mission_t is not None and mission_t >= MISSION_S,
            acked=frozenset(self.acks),
            rejected=frozenset(self.rejects),
        )
        self.acks, self.rejects = set(), set()
        values.update(override)
        return SupervisorInputs(**values)

    def apply(self, now: float, cmd: Command | None) -> None:
        if cmd is None:
            return
        self.sent.append((now, cmd))
        if cmd in self.ignore:
            return
        if cmd in self.refuse:
            self.rejects.add(cmd)
            return
        self.acks.add(cmd)
        if cmd is Command.SET_MODE_OFFBOARD:
            self.offboard = True
        elif cmd is Command.ARM:
            self.armed = True
        elif cmd in (Command.LAND, Command.HOLD):
            self.offboard = False
            self.t_land = now if cmd is Command.LAND else None
        elif cmd is Command.DISARM:
            self.armed = False


@dataclass
class Flight:
    sup: Supervisor
    ap: FakeAutopilot
    t: float = 0.0
    log: list[tuple[float, Decision]] = field(default_factory=list)

    @property
    def last(self) -> Decision | None:
        return self.log[-1][1] if self.log else None

    def step(self, dt: float = DT, **override) -> Decision:
        self.t += dt
        self.ap.tick(self.t)
        d = self.sup.update(self.t, self.ap.inputs(self.t, self.last, **override))
        self.ap.apply(self.t, d.command)
        self.log.append((self.t, d))
        return d

    def until(self, state: State, limit_s: float = 30.0, **override) -> Decision:
        end = self.t + limit_s
        while self.t < end:
            d = self.step(**override)
            if d.state is state:
                return d
        raise AssertionError(f"never reached {state}; at {self.sup.state}")

    def run(self, duration_s: float, dt: float = DT, **override) -> list[Decision]:
        out = []
        end = self.t + duration_s
        while self.t < end - 1e-12:
            out.append(self.step(dt, **override))
        return out

    def events(self):
        return [e for _, d in self.log for e in d.events]

    def states(self):
        return [d.state for _, d in self.log]


#: Parameters that pass the preflight check of either flavour (tests/service/test_param_gate.py
#: covers the check itself).
GOOD_PARAMS = {"GUID_OPTIONS": 8.0, "COM_OF_LOSS_T": 0.5}


def checked(sup: Supervisor) -> Supervisor:
    sup.set_param_check(GOOD_PARAMS)
    return sup


def flight(**settings_kw) -> Flight:
    return Flight(checked(Supervisor(SupervisorSettings(**settings_kw))), FakeAutopilot())


def in_mission(**settings_kw) -> Flight:
    f = flight(**settings_kw)
    f.until(State.MISSION)
    return f


def assert_one_event_per_transition(f: Flight) -> None:
    previous = State.IDLE
    for _, d in f.log:
        transitions = [e for e in d.events if e.to_state is not None]
        if d.state is previous:
            assert transitions == []
        else:
            assert len(transitions) == 1
            assert (transitions[0].from_state, transitions[0].to_state) == (previous, d.state)
        previous = d.state


def commands(f: Flight, cmd: Command) -> list[float]:
    return [t for t, c in f.ap.sent if c is cmd]


# -- nominal flight -------------------------------------------------------------------------------
def test_nominal_flight_visits_every_phase_with_one_event_each():
    f = flight()
    f.until(State.DONE)
    seen = list(dict.fromkeys(f.states()))
    assert seen == [
        State.PREFLIGHT,
        State.ARMING,
        State.TAKEOFF,
        State.MISSION,
        State.LANDING,
        State.STOPPED,
        State.DONE,
    ]
    assert_one_event_per_transition(f)
    kinds = [e.kind for e in f.events() if e.to_state is not None]
    assert kinds == [
        "preflight",
        "offboard_engaged",
        "armed",
        "takeoff_complete",
        "mission_finished",
        "mission_complete",
        "done",
    ]
    by_state = {}
    for _, d in f.log:
        by_state.setdefault(d.state, set()).add(d.setpoint)
    assert by_state[State.PREFLIGHT] == {Setpoint.NEUTRAL}
    assert by_state[State.ARMING] == {Setpoint.NEUTRAL}
    assert by_state[State.TAKEOFF] == {Setpoint.CONTROLLER}
    assert by_state[State.MISSION] == {Setpoint.CONTROLLER}
    assert by_state[State.STOPPED] == {Setpoint.NONE}
    assert [c for _, c in f.ap.sent] == [
        Command.SET_MODE_OFFBOARD,
        Command.ARM,
        Command.LAND,
        Command.DISARM,
    ]
    assert f.sup.state is State.DONE and f.last.mission_t_s is None
    f.run(1.0)
    assert f.states()[-100:] == [State.DONE] * 100


def test_mission_clock_starts_at_takeoff():
    f = flight()
    d = f.until(State.TAKEOFF)
    assert d.mission_t_s == 0.0
    d = f.step()
    assert d.mission_t_s == pytest.approx(DT)
    d = f.until(State.MISSION)
    assert d.mission_t_s == pytest.approx(TAKEOFF_S + DT, abs=1.5 * DT)


def test_idle_waits_for_heartbeat_and_state():
    f = flight()
    f.ap.heartbeat, f.ap.t_heartbeat = False, -100.0
    f.run(1.0)
    assert set(f.states()) == {State.IDLE}
    assert {d.setpoint for _, d in f.log} == {Setpoint.NONE}
    f.ap.heartbeat = True
    f.ap.state_stream, f.ap.t_state = False, None
    f.run(1.0)
    assert set(f.states()) == {State.IDLE}
    f.ap.state_stream = True
    assert f.step().state is State.PREFLIGHT


def test_idle_waits_for_start_request():
    f = flight()
    f.run(1.0, start_requested=False)
    assert set(f.states()) == {State.IDLE}
    assert f.step().state is State.PREFLIGHT


def test_never_seen_heartbeat_counts_as_lost():
    f = flight()
    f.run(0.1, heartbeat_age_s=None)
    assert set(f.states()) == {State.IDLE}


# -- the PX4 rule and command retries -------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    st.floats(1.01, 3.0),
    st.lists(st.floats(0.001, 0.05), min_size=400, max_size=400),
)
def test_mode_request_only_after_prestream(prestream_s, gaps):
    f = flight(prestream_s=prestream_s)
    first_stream = None
    for gap in itertools.islice(itertools.cycle(gaps), 100000):
        d = f.step(gap)
        if d.setpoint is Setpoint.NEUTRAL and first_stream is None:
            first_stream = f.t
        if d.command is Command.SET_MODE_OFFBOARD:
            assert first_stream is not None
            assert f.t - first_stream > prestream_s
            # streaming continued without a gap up to the request
            assert all(dd.setpoint is Setpoint.NEUTRAL for t, dd in f.log if t >= first_stream)
            return
    raise AssertionError("no mode request")


def test_mode_request_is_retried_not_spammed_then_gives_up():
    f = flight(command_retry_s=0.5, mode_timeout_s=3.0)
    f.ap.ignore.add(Command.SET_MODE_OFFBOARD)
    d = f.until(State.STOPPED)
    times = commands(f, Command.SET_MODE_OFFBOARD)
    assert len(times) == 6  # 3.0 s / 0.5 s
    assert all(b - a >= 0.5 - 1e-9 for a, b in itertools.pairwise(times))
    assert d.events[-1].kind == "mode_refused" and d.setpoint is Setpoint.NONE


def test_rejected_command_publishes_event_and_is_retried():
    f = flight(command_retry_s=0.5, arm_timeout_s=2.0)
    f.ap.refuse.add(Command.ARM)
    f.until(State.HANDBACK)
    times = commands(f, Command.ARM)
    assert len(times) == 4  # ~0, 0.5, 1.0, 1.5 s into ARMING (timeout at 2.0 s)
    assert all(b - a >= 0.5 - 1e-9 for a, b in itertools.pairwise(times))
    rejected = [e for e in f.events() if e.kind == "command_rejected"]
    assert len(rejected) == 4 and "rejected arm in ARMING" in rejected[0].message
    assert f.log[-1][1].events[-1].kind == "arm_refused"


def test_acknowledged_command_is_not_resent():
    f = flight(command_retry_s=0.1, arm_timeout_s=3.0)
    f.ap.ignore.add(Command.ARM)
    f.until(State.ARMING)
    f.step(acked=frozenset({Command.ARM}))
    f.run(1.0)
    assert len(commands(f, Command.ARM)) == 1
    assert f.sup.state is State.ARMING


# -- stale state: HOLD then HANDBACK (bounded) ----------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.02, 1.0),
    st.floats(0.05, 3.0),
    st.floats(0.1, 1.0),
    st.lists(st.floats(0.001, 0.06), min_size=50, max_size=200),
    st.lists(st.floats(0.0, 0.015), min_size=1, max_size=30),
    st.sampled_from(["hold", "land"]),
)
def test_handback_request_time_is_bounded(timeout_s, hold_s, retry_s, gaps, jitter, mode):
    f = in_mission(
        state_timeout_s=timeout_s, stale_hold_s=hold_s, command_retry_s=retry_s,
        handback_mode=mode, resume_after_stale=True,
    )  # fmt: skip
    # Irregular arrivals (age within the timeout), then the state stops arriving.
    for j in jitter:
        f.step(min(j, timeout_s / 2))
    f.ap.state_stream = False
    t_last = f.ap.t_state
    want = Command.HOLD if mode == "hold" else Command.LAND
    f.ap.ignore.add(want)
    hold_seen = False
    for gap in itertools.islice(itertools.cycle(gaps), 100000):
        d = f.step(gap, mission_finished=False)
        hold_seen |= d.state is State.HOLD
        if d.state is State.HOLD:
            assert d.setpoint is Setpoint.HOVER_LEVEL and d.command is None
        if d.command is want:
            assert d.state is State.HANDBACK
            assert f.t >= t_last + timeout_s + hold_s - 1e-9
            assert f.t <= t_last + timeout_s + hold_s + max(gaps) + 1e-9
            assert hold_seen or gap >= hold_s  # HOLD skipped only if one gap spans the hold
            return
        assert f.t <= t_last + timeout_s + hold_s + max(gaps) + 1e-9
    raise AssertionError("no hand-back request")


def test_stale_state_goes_hold_then_handback_then_stopped_on_ack():
    f = in_mission(state_timeout_s=0.2, stale_hold_s=1.0, command_retry_s=0.25)
    f.ap.state_stream = False
    f.ap.ignore.add(Command.HOLD)
    d = f.until(State.HOLD)
    assert d.events[-1].kind == "state_stale" and d.setpoint is Setpoint.HOVER_LEVEL
    d = f.until(State.HANDBACK)
    assert d.command is Command.HOLD and d.setpoint is Setpoint.HOVER_LEVEL
    f.run(1.0)
    times = commands(f, Command.HOLD)
    assert len(times) == 4 and all(b - a >= 0.25 - 1e-9 for a, b in itertools.pairwise(times))
    d = f.step(acked=frozenset({Command.HOLD}))
    assert d.state is State.STOPPED and d.setpoint is Setpoint.NONE and d.command is None
    assert d.events[-1].kind == "handback_complete"
    assert_one_event_per_transition(f)


def test_handback_done_when_autopilot_changes_mode_itself():
    f = in_mission()
    f.ap.state_stream = False
    f.ap.ignore.add(Command.HOLD)
    f.until(State.HANDBACK)
    d = f.step(in_offboard_mode=False)
    assert d.state is State.STOPPED and "autopilot changed mode" in d.events[-1].message


def test_handback_gives_up_after_timeout():
    f = in_mission(handback_timeout_s=2.0)
    f.ap.state_stream = False
    f.ap.ignore.add(Command.HOLD)
    f.until(State.HANDBACK)
    t0 = f.t
    d = f.until(State.STOPPED)
    assert f.t - t0 == pytest.approx(2.0, abs=1.5 * DT)
    assert d.events[-1].kind == "handback_timeout" and d.events[-1].severity.value == "critical"


def test_handback_mode_land_sends_land():
    f = in_mission(handback_mode="land")
    f.ap.state_stream = False
    f.until(State.STOPPED)
    assert commands(f, Command.LAND) and not commands(f, Command.HOLD)


def test_stale_state_recovers_within_hold():
    f = in_mission(state_timeout_s=0.1, stale_hold_s=1.0, recover_s=0.2)
    f.ap.state_stream = False
    f.until(State.HOLD)
    f.run(0.3)
    paused = f.last.mission_t_s
    assert {d.mission_t_s for d in f.run(0.2)} == {paused}  # the mission clock pauses in HOLD
    f.ap.state_stream = True
    t_back = f.t + DT
    d = f.until(State.MISSION)
    assert f.t - t_back == pytest.approx(0.2, abs=1.5 * DT)  # fresh for recover_s first
    assert d.events[-1].kind == "state_recovered"
    assert d.setpoint is Setpoint.CONTROLLER
    assert d.mission_t_s == pytest.approx(paused)
    assert f.step().mission_t_s == pytest.approx(paused + DT)


def test_stale_during_takeoff_resumes_takeoff():
    f = flight(state_timeout_s=0.1)
    f.until(State.TAKEOFF)
    f.ap.state_stream = False
    f.until(State.HOLD)
    f.ap.state_stream = True
    d = f.until(State.TAKEOFF, limit_s=0.5)
    assert d.events[-1].from_state is State.HOLD


def test_flapping_state_does_not_resume_and_hands_back_in_time():
    f = in_mission(state_timeout_s=0.05, stale_hold_s=1.0, recover_s=0.2)
    f.ap.ignore.add(Command.HOLD)
    f.ap.state_stream = False
    t_last = f.ap.t_state
    while f.sup.state is not State.HANDBACK:
        # 0.1 s fresh, 0.1 s stale, ...: never fresh for recover_s
        f.ap.state_stream = round((f.t - t_last) / 0.1) % 2 == 1
        f.step()
        assert f.t < t_last + 2.0
    assert f.t <= t_last + 0.05 + 1.0 + DT + 1e-9
    assert [e.kind for e in f.events() if e.to_state][-2:] == ["state_stale", "hold_timeout"]


def test_no_resume_when_disabled():
    f = in_mission(state_timeout_s=0.1, stale_hold_s=0.5, resume_after_stale=False)
    f.ap.state_stream = False
    f.until(State.HOLD)
    f.ap.state_stream = True
    f.ap.ignore.add(Command.HOLD)
    f.run(0.2)
    assert f.sup.state is State.HOLD
    d = f.until(State.HANDBACK)
    assert d.command is Command.HOLD


@pytest.mark.parametrize(
    "bad", [{"state_finite": False}, {"state_age_s": float("nan")}, {"state_age_s": -5.0}]
)
def test_non_finite_state_counts_as_stale(bad):
    f = in_mission()
    d = f.step(**bad)
    assert d.state is State.HOLD


def test_slightly_negative_age_is_fresh():
    f = in_mission(state_timeout_s=0.2)
    assert {d.state for d in f.run(0.5, state_age_s=-0.01)} == {State.MISSION}


def test_stale_before_takeoff():
    f = flight()
    f.until(State.PREFLIGHT)
    f.ap.state_stream = False
    assert f.until(State.IDLE).events[-1].kind == "state_stale"
    f = flight()
    f.ap.ignore.add(Command.ARM)
    f.until(State.ARMING)
    f.ap.state_stream = False
    assert f.until(State.HANDBACK).events[-1].kind == "state_stale"


# -- heartbeat and external mode changes ----------------------------------------------------------
@pytest.mark.parametrize(
    "phase", [State.PREFLIGHT, State.ARMING, State.TAKEOFF, State.MISSION, State.HOLD]
)
def test_heartbeat_lost_stops_commanding(phase):
    f = flight(heartbeat_timeout_s=1.5)
    f.ap.ignore.add(Command.ARM if phase is State.ARMING else Command.HOLD)
    if phase is State.HOLD:
        f.until(State.MISSION)
        f.ap.state_stream = False
    f.until(phase)
    f.ap.heartbeat = False
    t_lost = f.ap.t_heartbeat
    d = f.until(State.STOPPED)
    assert d.events[-1].kind == "heartbeat_lost" and d.setpoint is Setpoint.NONE
    assert 1.5 < f.t - t_lost <= 1.5 + DT + 1e-9
    f.run(0.5)
    assert {dd.setpoint for dd in f.run(0.5)} == {Setpoint.NONE}
    assert f.sup.state is State.STOPPED  # no heartbeat: cannot know the vehicle is down


def _flight_in(phase: State):
    """A flight brought to ``phase`` (HOLD: the state stream stopped in MISSION), with the
    command that would move it on ignored."""
    f = flight()
    f.ap.ignore.add(Command.ARM if phase is State.ARMING else Command.HOLD)
    if phase is State.HOLD:
        f.until(State.MISSION)
        f.ap.state_stream = False
    f.until(phase)
    return f


@pytest.mark.parametrize("phase", [State.ARMING, State.TAKEOFF, State.MISSION, State.HOLD])
def test_pilot_takeover_stops_in_the_same_cycle(phase):
    f = _flight_in(phase)
    f.ap.offboard = False
    d = f.step()
    assert d.state is State.STOPPED and d.setpoint is Setpoint.NONE and d.command is None
    assert [e.kind for e in d.events if e.to_state] == ["pilot_took_over"]
    assert "pilot took over" in d.events[-1].message


@pytest.mark.parametrize("phase", [State.TAKEOFF, State.MISSION, State.HOLD])
def test_disarmed_in_flight_stops_commanding_in_the_same_cycle(phase):
    """A kill switch or the autopilot's auto-disarm: nothing more is sent (no hand-back
    command to a disarmed vehicle), and it is DONE once down."""
    f = _flight_in(phase)
    f.ap.armed = False
    d = f.step()
    assert d.state is State.STOPPED and d.setpoint is Setpoint.NONE and d.command is None
    assert [e.kind for e in d.events if e.to_state] == ["disarmed_in_flight"]
    assert d.events[-1].severity is Severity.CRITICAL and phase.name in d.events[-1].message
    later = f.run(0.5)
    assert {dd.setpoint for dd in later} == {Setpoint.NONE}
    assert {dd.command for dd in later} == {None}
    f.ap.landed, f.ap.state_stream = True, True
    assert f.step().state is State.DONE


WHY = "the mission starts at z = -1.00 m, not above the vehicle's estimate z = -1.05 m"


def test_takeoff_refused_before_anything_is_commanded():
    f = flight()
    d = f.step(takeoff_refusal=WHY)
    assert d.state is State.STOPPED and d.setpoint is Setpoint.NONE and d.command is None
    assert [e.kind for e in d.events if e.to_state] == ["takeoff_refused"]
    assert d.events[-1].severity is Severity.ERROR and WHY in d.events[-1].message
    later = f.run(1.0)
    assert {dd.state for dd in later} == {State.STOPPED}    # refused: never DONE
    assert {dd.command for dd in later} == {None} and f.ap.sent == []


@pytest.mark.parametrize("phase", [State.PREFLIGHT, State.ARMING])
def test_takeoff_refused_after_the_mode_request_hands_back(phase):
    f = _flight_in(phase)
    d = f.step(takeoff_refusal=WHY)
    assert d.state is State.HANDBACK and [e.kind for e in d.events if e.to_state] == [
        "takeoff_refused"]
    assert WHY in d.events[-1].message
    assert State.TAKEOFF not in {dd.state for _, dd in f.log}


def test_stopped_becomes_done_when_landed_and_disarmed():
    f = in_mission()
    f.ap.offboard = False
    f.step()
    f.run(1.0)
    assert f.sup.state is State.STOPPED
    f.ap.armed, f.ap.landed = False, True
    d = f.step()
    assert d.state is State.DONE and d.events[-1].kind == "done"


# -- landing --------------------------------------------------------------------------------------
def test_landing_retries_land_then_disarms():
    f = flight(command_retry_s=0.5, disarm_after_s=1.0)
    f.ap.ignore.add(Command.LAND)
    f.until(State.LANDING)
    f.run(1.2)
    assert len(commands(f, Command.LAND)) == 3
    assert {d.setpoint for d in f.run(0.1)} == {Setpoint.CONTROLLER}
    f.ap.ignore.clear()
    f.until(State.STOPPED)
    land_t, disarm_t = commands(f, Command.LAND)[-1], commands(f, Command.DISARM)[0]
    assert disarm_t - land_t == pytest.approx(1.0 + 1.0, abs=2 * DT)  # lands after 1 s
    assert f.step().state is State.DONE


def test_landing_with_auto_disarm_sends_no_disarm():
    f = flight()
    f.ap.auto_disarm = True
    f.until(State.DONE)
    assert not commands(f, Command.DISARM)


# -- controller status, covariance, estimator reset -----------------------------------------------
def test_bad_controller_status_falls_back_to_level_hover_and_recovers():
    f = in_mission(bad_status_cycles=5)
    bad = [f.step(controller_status=ControllerStatus.NOT_OK) for _ in range(8)]
    assert [d.setpoint for d in bad] == [Setpoint.CONTROLLER] * 5 + [Setpoint.HOVER_LEVEL] * 3
    assert [d.controller_degraded for d in bad] == [False] * 5 + [True] * 3
    assert [e.kind for d in bad for e in d.events] == ["controller_degraded"]
    assert bad[5].events[0].t_s == f.log[-3][0]
    d = f.step(controller_status=ControllerStatus.INTERMEDIATE)
    assert d.setpoint is Setpoint.CONTROLLER and [e.kind for e in d.events] == [
        "controller_recovered"
    ]
    # The count restarts: intermittent NOT_OK never degrades.
    for _ in range(20):
        d1 = f.step(controller_status=ControllerStatus.NOT_OK)
        d2 = f.step()
        assert d1.setpoint is d2.setpoint is Setpoint.CONTROLLER
    assert f.sup.state is State.MISSION


def test_invalid_covariance_keeps_flying_with_rate_limited_events():
    f = in_mission(warning_interval_s=10.0)
    out = f.run(2.0, covariance_valid=False, mission_finished=False)
    assert {d.setpoint for d in out} == {Setpoint.CONTROLLER} and f.sup.state is State.MISSION
    assert [e.kind for d in out for e in d.events] == ["covariance_invalid"]
    flapping = []
    for _ in range(100):
        flapping += [
            f.step(mission_finished=False),
            f.step(covariance_valid=False, mission_finished=False),
        ]
    kinds = [e.kind for d in flapping for e in d.events]
    assert kinds == ["covariance_valid"]  # later onsets within 10 s are not re-published
    f.run(10.0, mission_finished=False)
    d = f.step(covariance_valid=False, mission_finished=False)
    assert [e.kind for e in d.events] == ["covariance_invalid"]


def test_estimator_reset_reanchors_for_one_cycle():
    f = in_mission()
    first = f.run(0.2, reset_counter=3)
    assert not any(d.reanchor_reference for d in first) and not any(d.events for d in first)
    d = f.step(reset_counter=4)
    assert d.reanchor_reference and d.reset_learners
    assert [e.kind for e in d.events] == ["estimator_reset"] and "3 -> 4" in d.events[0].message
    after = f.run(0.2, reset_counter=4)
    assert not any(d.reanchor_reference or d.events for d in after)
    assert f.sup.state is State.MISSION


# -- random inputs: invariants --------------------------------------------------------------------
_random_inputs = st.builds(
    SupervisorInputs,
    heartbeat_age_s=st.one_of(st.none(), st.floats(0.0, 5.0)),
    in_offboard_mode=st.booleans(),
    armed=st.booleans(),
    landed=st.booleans(),
    state_age_s=st.one_of(st.none(), st.floats(0.0, 0.5)),
    state_finite=st.booleans(),
    covariance_valid=st.booleans(),
    reset_counter=st.integers(0, 2),
    controller_status=st.sampled_from(ControllerStatus),
    takeoff_complete=st.booleans(),
    mission_finished=st.booleans(),
    acked=st.frozensets(st.sampled_from(Command)),
    rejected=st.frozensets(st.sampled_from(Command)),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.3), _random_inputs), min_size=1, max_size=120))
def test_invariants_under_arbitrary_inputs(steps):
    s = SupervisorSettings(command_retry_s=0.2)
    sup, t, previous = checked(Supervisor(s)), 0.0, State.IDLE
    last_sent: dict[Command, float] = {}
    for gap, inp in steps:
        t += gap
        d = sup.update(t, inp)
        transitions = [e for e in d.events if e.to_state is not None]
        assert len(transitions) == (d.state is not previous)
        if transitions:
            assert (transitions[0].from_state, transitions[0].to_state) == (previous, d.state)
        if d.command is not None:
            assert t - last_sent.get(d.command, -1e9) >= 0.2 - 1e-12
            last_sent[d.command] = t
        if d.state in (State.IDLE, State.STOPPED, State.DONE):
            assert d.setpoint is Setpoint.NONE and d.command is None
        if previous is State.DONE:
            assert d.state is State.DONE
        previous = d.state


# -- settings and purity --------------------------------------------------------------------------
_POSITIVE = "must be a finite number > 0, got"
_COUNT = "must be an integer >= 0, got"


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"state_timeout_s": 0}, f"state_timeout_s: {_POSITIVE} 0"),
        ({"stale_hold_s": float("inf")}, f"stale_hold_s: {_POSITIVE} inf"),
        ({"command_retry_s": "1"}, f"command_retry_s: {_POSITIVE} '1'"),
        ({"bad_status_cycles": -1}, f"bad_status_cycles: {_COUNT} -1"),
        ({"bad_status_cycles": 2.0}, f"bad_status_cycles: {_COUNT} 2.0"),
        ({"handback_mode": "rtl"}, "handback_mode: must be one of ['hold', 'land'], got 'rtl'"),
        ({"autopilot": "inav"}, "autopilot: must be one of ['px4', 'ardupilot'], got 'inav'"),
        ({"resume_after_stale": 1}, "resume_after_stale: must be true or false, got 1"),
        (
            {"prestream_s": 0.8},
            "prestream_s: PX4 needs > 1.0 s of setpoints before OFFBOARD, got 0.8",
        ),
    ],
)
def test_settings_validation(kw, message):
    with pytest.raises(ValueError, match="^" + re.escape("SupervisorSettings." + message) + "$"):
        SupervisorSettings(**kw)


def test_settings_defaults_and_ardupilot():
    s = SupervisorSettings()
    assert s.prestream_s == 1.2 and s.handback_command is Command.HOLD
    a = SupervisorSettings(autopilot="ardupilot", prestream_s=0.5, handback_mode="land")
    assert a.offboard_mode_name == "GUIDED_NOGPS" and a.handback_command is Command.LAND
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.prestream_s = 2.0  # type: ignore[misc]


def test_time_must_not_go_backwards():
    sup = Supervisor()
    sup.update(1.0, SupervisorInputs())
    with pytest.raises(ValueError, match=r"now_s: must be finite and non-decreasing, got 0\.5"):
        sup.update(0.5, SupervisorInputs())
    with pytest.raises(ValueError, match="now_s"):
        sup.update(float("nan"), SupervisorInputs())


def test_deterministic_replay():
    a, b = flight(), flight()
    a.until(State.DONE)
    b.until(State.DONE)
    assert a.log == b.log


def test_supervisor_is_pure():
    tree = ast.parse(pathlib.Path(sv.__file__).read_text())
    imported = {
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for alias in node.names
    } | {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imported <= {"__future__", "dataclasses", "enum", "math"}


def test_wiring_with_a_real_mission():
    """The intended wiring: flags from the mission at Decision.mission_t_s; re-anchor on reset."""
    from repc_companion.mission import WaypointLaps, with_takeoff

    laps = WaypointLaps((0.0, 0.0, -1.5), (3.6, 0.0, -1.5), 2, 2.7, 3.0)
    mission = with_takeoff(laps, 0.8, hover_s=1.0)
    takeoff_end_s = mission.segment_starts_s[-1]
    f = flight()
    d, counter, lap_seen = f.last, 0, set()
    while d is None or d.state is not State.STOPPED:
        t_m = None if d is None else d.mission_t_s
        if f.t > 4.0 and counter == 0:
            counter = 1  # one estimator reset mid-flight
        d = f.step(
            takeoff_complete=t_m is not None and t_m >= takeoff_end_s,
            mission_finished=t_m is not None and t_m >= mission.duration_s,
            reset_counter=counter,
        )
        if d.reanchor_reference:
            before = mission.reference(d.mission_t_s)
            mission = mission.shifted((0.1, -0.2, 0.0))
            assert mission.reference(d.mission_t_s)[:3] == pytest.approx(
                before[:3] + np.array([0.1, -0.2, 0.0])
            )
        if d.state is State.MISSION:
            lap_seen.add(mission.lap_index(d.mission_t_s))
        assert f.t < 60.0
    assert lap_seen == {0, 1}
    assert [e.kind for e in f.events()].count("estimator_reset") == 1
    assert f.log[-1][1].events[-1].kind == "mission_complete"


# -- tracking failsafe ----------------------------------------------------------------------------
def test_tracking_lost_for_long_enough_hands_back():
    f = in_mission(tracking_error_max_m=1.0, tracking_lost_s=0.5, handback_mode="land")
    t0 = f.t
    d = f.until(State.HANDBACK, limit_s=2.0, tracking_error_m=1.2)
    assert f.t - t0 == pytest.approx(0.5 + DT, abs=1.5 * DT)   # not before; the clock runs
    #                                                             from the first cycle above it
    ev = d.events[-1]
    assert ev.kind == "tracking_lost" and ev.severity.value == "critical"
    assert "1.20 m from the reference (limit 1 m)" in ev.message and "handing back (land)" \
        in ev.message and "MISSION" in ev.message
    assert d.command is Command.LAND and d.setpoint is Setpoint.HOVER_LEVEL
    assert_one_event_per_transition(f)


@pytest.mark.parametrize("dip", [0.8, None, float("nan")])
def test_tracking_timer_restarts_when_the_error_comes_back_or_is_unknown(dip):
    f = in_mission(tracking_error_max_m=1.0, tracking_lost_s=0.5)
    for _ in range(5):               # 0.4 s above the limit, then one cycle without
        f.run(0.4, tracking_error_m=1.5)
        f.step(tracking_error_m=dip)
    assert f.sup.state is State.MISSION and not commands(f, Command.HOLD)
    f.until(State.HANDBACK, limit_s=1.0, tracking_error_m=1.5)


def test_tracking_divergence_runs_on_from_takeoff_into_the_mission():
    f = flight(tracking_error_max_m=1.0, tracking_lost_s=0.5)
    f.until(State.TAKEOFF)
    while f.sup.state is State.TAKEOFF:
        f.step(tracking_error_m=0.2)
    assert f.sup.state is State.MISSION
    # above the limit from 0.3 s before the mission starts: handed back 0.2 s into it
    f2 = flight(tracking_error_max_m=1.0, tracking_lost_s=0.5)
    f2.until(State.TAKEOFF)
    t_mission = None
    while f2.sup.state is not State.HANDBACK and f2.t < 30:
        left = TAKEOFF_S - (f2.last.mission_t_s or 0.0)
        d = f2.step(tracking_error_m=1.5 if left <= 0.3 + 1e-9 else 0.2)
        if d.state is State.MISSION and t_mission is None:
            t_mission = f2.t
    assert t_mission is not None and f2.sup.state is State.HANDBACK
    assert f2.t - t_mission == pytest.approx(0.2, abs=2.5 * DT)


def test_tracking_is_not_judged_outside_takeoff_and_mission():
    f = in_mission(tracking_error_max_m=1.0, tracking_lost_s=0.3, state_timeout_s=0.1,
                   stale_hold_s=5.0, recover_s=0.1)
    f.ap.state_stream = False
    f.until(State.HOLD, tracking_error_m=0.1)
    f.run(1.0, tracking_error_m=9.0)           # in HOLD: not judged (and the timer is reset)
    assert f.sup.state is State.HOLD
    f.ap.state_stream = True
    f.until(State.MISSION, tracking_error_m=9.0)
    t0 = f.t
    f.until(State.HANDBACK, tracking_error_m=9.0)
    assert f.t - t0 == pytest.approx(0.3 + DT, abs=1.5 * DT)   # a fresh timer after HOLD


def test_tracking_failsafe_off_with_an_infinite_limit():
    f = in_mission(tracking_error_max_m=float("inf"))
    f.run(3.0, tracking_error_m=1e6)
    assert f.sup.state in (State.MISSION, State.LANDING)
    with pytest.raises(ValueError, match="tracking_lost_s: must be a finite number > 0"):
        SupervisorSettings(tracking_lost_s=float("inf"))
    with pytest.raises(ValueError, match="tracking_error_max_m: must be a number > 0"):
        SupervisorSettings(tracking_error_max_m=0.0)
