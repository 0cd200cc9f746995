"""Mode and failsafe supervisor: a pure, deterministic state machine (DESIGN.md section 3).

No asyncio, sockets or clocks: the caller passes the monotonic time ``now_s`` and a snapshot of
the inputs to :meth:`Supervisor.update` once per control cycle and acts on the returned
:class:`Decision` (which setpoint to stream, which command to send, which events to publish,
whether to re-anchor the reference and reset the learners).

Nominal flight::

    IDLE --heartbeat, fresh state, start_requested, parameter check passed--> PREFLIGHT
    --streamed > prestream_s, mode request, autopilot in offboard--> ARMING --armed--> TAKEOFF
    --takeoff_complete--> MISSION --mission_finished--> LANDING (LAND requested)
    --landed + disarmed--> STOPPED --> DONE

Failsafes (every transition publishes exactly one :class:`Event` with ``to_state`` set):

* heartbeat older than ``heartbeat_timeout_s`` (or never seen) in any commanding state
  -> STOPPED (stop commanding).
* the autopilot leaves the offboard mode while we fly it (ARMING, TAKEOFF, MISSION, HOLD)
  -> STOPPED in the same cycle ("pilot took over").
* the autopilot reports disarmed in TAKEOFF, MISSION or HOLD (a kill switch, its auto-disarm,
  its own failsafe; the mode may stay) -> STOPPED in the same cycle, nothing handed back.
* a takeoff the estimate makes impossible (``takeoff_refusal``: the mission's start not above
  the vehicle) -> STOPPED from IDLE (refused: nothing commanded), HANDBACK from PREFLIGHT or
  ARMING; TAKEOFF is never entered with it.
* state sample older than ``state_timeout_s``, absent or non-finite in TAKEOFF/MISSION -> HOLD
  (level hover setpoint); fresh again for ``recover_s`` (hysteresis against a flapping
  state) before ``stale_hold_s`` has passed -> back (if ``resume_after_stale``; the mission
  clock paused meanwhile), else HANDBACK once ``stale_hold_s`` has passed since the state went
  stale. The hand-back request is therefore sent at most
  ``state_timeout_s + stale_hold_s + one cycle`` after the last fresh sample.
* HANDBACK requests HOLD (loiter) or LAND (``handback_mode``), retried every
  ``command_retry_s`` until acknowledged or the autopilot leaves the offboard mode -> STOPPED;
  after ``handback_timeout_s`` -> STOPPED anyway (the autopilot's own offboard-loss failsafe
  takes over once setpoints stop).
* controller status NOT_OK for more than ``bad_status_cycles`` consecutive cycles -> level hover
  setpoint (``Decision.controller_degraded``) + event; back to the controller when it reports
  OK or INTERMEDIATE again (+ event). Up to ``bad_status_cycles`` the setpoint stays
  ``CONTROLLER`` (the controller's own fallback command).
* invalid covariance -> keep flying (the controller uses its conservative bound) and publish
  one event per onset, at most one per ``warning_interval_s``.
* estimator reset (``reset_counter`` changed) -> ``reanchor_reference`` and ``reset_learners``
  for that one cycle + event.
* tracking lost: in TAKEOFF/MISSION the estimate farther than ``tracking_error_max_m`` from
  the reference position for ``tracking_lost_s`` -> HANDBACK ("tracking_lost"). A controller
  that cannot follow its reference (a wrong thrust model or hover throttle, a frame mix-up, a
  runaway learner) is handed to the autopilot before it flies away; the estimate, not the
  truth, is what the companion has, so a drifting estimator is the autopilot's failsafe.

STOPPED means "not commanding" (pilot/autopilot in charge, heartbeat lost, hand-back done,
mission complete, flight refused); it becomes the terminal DONE once the vehicle is seen landed
and disarmed with a live heartbeat (not after a refused flight: that stays STOPPED). Nothing
leaves STOPPED otherwise: resuming is a human decision. :attr:`Supervisor.stop_reason` says why
it stopped; :attr:`Supervisor.terminal` is True in DONE and after ``stopped_terminal_s`` in
STOPPED (default inf: a daemon on a vehicle stays up; the demo sets a few seconds so that a
flight that cannot end exits instead of waiting for its timeout).

Preflight parameter check (``param_check``): the caller reads the autopilot parameters of
:data:`REQUIRED_PARAMS` after discovery and passes them to :meth:`Supervisor.set_param_check`;
:func:`judge_params` decides. Until the check has passed the supervisor stays in IDLE: it never
requests the offboard mode nor arms. A parameter with a value we must not fly with (ArduPilot
``GUID_OPTIONS`` without bit 3: ``thrust`` would be read as a climb rate, a fly-away) -> STOPPED
with an ERROR event naming the parameter, its value and the fix. No answer -> an ERROR event and
STOPPED (``require``) or flying on (``warn``). ``off``: no check (the gate is open).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field


class State(enum.Enum):
    IDLE = "idle"  # waiting for the autopilot (heartbeat) and a fresh state
    PREFLIGHT = "preflight"  # streaming neutral setpoints, then requesting the offboard mode
    ARMING = "arming"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    LANDING = "landing"
    HOLD = "hold"  # state stale: level hover for at most stale_hold_s
    HANDBACK = "handback"  # requesting HOLD/LOITER or LAND from the autopilot
    STOPPED = "stopped"  # not commanding
    DONE = "done"  # terminal

    # Members are singletons compared by identity: the identity hash is consistent with that
    # and a C slot, where Enum's is a Python call (four set lookups per cycle).
    __hash__ = object.__hash__


class Setpoint(enum.Enum):
    """What to stream this cycle."""

    CONTROLLER = "controller"  # the controller's attitude + thrust command
    HOVER_LEVEL = "hover_level"  # level attitude, hover thrust (airborne fallback)
    NEUTRAL = "neutral"  # level attitude, idle thrust (on the ground, before/while arming)
    NONE = "none"  # stream nothing


class Command(enum.Enum):
    """Autopilot commands (the link layer maps them to PX4/ArduPilot specifics).

    TAKEOFF is part of the vocabulary for the link layer; this supervisor never sends it:
    in offboard/GUIDED_NOGPS the controller flies the mission's takeoff segment itself.
    """

    SET_MODE_OFFBOARD = "set_mode_offboard"  # PX4 OFFBOARD / ArduPilot GUIDED_NOGPS
    ARM = "arm"
    TAKEOFF = "takeoff"
    LAND = "land"
    HOLD = "hold"  # PX4 AUTO.LOITER (HOLD) / ArduPilot LOITER
    DISARM = "disarm"


class ControllerStatus(enum.Enum):
    OK = "ok"
    INTERMEDIATE = "intermediate"  # experience miss: intermediate controller (still valid)
    NOT_OK = "not_ok"


class Severity(enum.Enum):
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"
    CRITICAL = "critical"


@dataclass(frozen=True)
class Event:
    """A publishable event. Transitions carry ``from_state`` and ``to_state``."""

    t_s: float
    kind: str
    severity: Severity
    message: str
    from_state: State | None = None
    to_state: State | None = None


AUTOPILOTS = {"px4": "OFFBOARD", "ardupilot": "GUIDED_NOGPS"}
HANDBACK_MODES = {"hold": Command.HOLD, "land": Command.LAND}
PARAM_CHECKS = ("require", "warn", "off")
#: Where ``SupervisorInputs.heartbeat_age_s`` is measured (the caller measures it): "wall" (the
#: monotonic clock: a real vehicle) or "autopilot" (the state samples' clock: a lockstep
#: simulator whose 1 Hz heartbeat follows simulated time; needs ``loop.trigger: state``).
HEARTBEAT_CLOCKS = ("wall", "autopilot")

#: The autopilot parameters the daemon depends on, read before it may request the offboard mode.
REQUIRED_PARAMS = {"ardupilot": ("GUID_OPTIONS",), "px4": ("COM_OF_LOSS_T",)}
#: ArduPilot GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET ``thrust`` is thrust, not a climb rate.
GUID_OPTIONS_THRUST_BIT = 8
#: Above this PX4's COM_OF_LOSS_T is reported as a warning (PX4's default is 1 s).
PX4_OFFBOARD_LOSS_WARN_S = 1.0


class ParamCheck(enum.Enum):
    PENDING = "pending"  # not judged yet (or never, with param_check off)
    PASSED = "passed"
    FAILED = "failed"  # a parameter we must not fly with
    NO_ANSWER = "no_answer"  # the autopilot did not report a required parameter


@dataclass(frozen=True)
class ParamVerdict:
    """:func:`judge_params`' outcome: ``message`` says what was read (and the fix on failure);
    ``warnings`` are reported but do not block."""

    outcome: ParamCheck
    message: str
    warnings: tuple[str, ...] = ()
    parameter: str = ""


def _fmt(value) -> str:
    if value is None:
        return "no answer"
    if isinstance(value, float) and math.isfinite(value) and value == int(value):
        return str(int(value))
    return repr(value)


def judge_params(autopilot: str, values: dict) -> ParamVerdict:
    """Judge the parameters read from the autopilot (name -> value, None = no answer).

    ArduPilot: GUID_OPTIONS must have bit 3 (8). PX4: COM_OF_LOSS_T is reported, a warning
    above 1 s. Never raises on bad numbers (a non-finite GUID_OPTIONS fails the check).
    """
    names = REQUIRED_PARAMS.get(autopilot, ())
    missing = [n for n in names if values.get(n) is None]
    if missing:
        return ParamVerdict(
            ParamCheck.NO_ANSWER,
            f"no answer from the autopilot for parameter {', '.join(missing)}",
            parameter=missing[0],
        )
    if autopilot == "ardupilot":
        v = values["GUID_OPTIONS"]
        ok = isinstance(v, int | float) and math.isfinite(v)
        if ok and int(v) & GUID_OPTIONS_THRUST_BIT:
            return ParamVerdict(
                ParamCheck.PASSED,
                f"GUID_OPTIONS = {_fmt(v)}: bit 3 set, SET_ATTITUDE_TARGET thrust is thrust",
                parameter="GUID_OPTIONS",
            )
        fix = int(v) | GUID_OPTIONS_THRUST_BIT if ok and v >= 0 else GUID_OPTIONS_THRUST_BIT
        return ParamVerdict(
            ParamCheck.FAILED,
            f"GUID_OPTIONS = {_fmt(v)}: bit 3 clear, ArduCopter would read our thrust as a climb "
            f"rate; set GUID_OPTIONS to {fix} (bit 3: thrust as thrust)",
            parameter="GUID_OPTIONS",
        )
    if autopilot == "px4":
        v = values["COM_OF_LOSS_T"]
        text = f"COM_OF_LOSS_T = {_fmt(v)} s"
        warnings: tuple[str, ...] = ()
        finite = isinstance(v, int | float) and math.isfinite(v)
        if not finite or v > PX4_OFFBOARD_LOSS_WARN_S:
            warnings = (
                f"{text} > {PX4_OFFBOARD_LOSS_WARN_S} s: when our setpoints stop, PX4 keeps "
                f"flying the last one that long before its offboard-loss failsafe; consider "
                f"COM_OF_LOSS_T <= {PX4_OFFBOARD_LOSS_WARN_S}",
            )
        return ParamVerdict(ParamCheck.PASSED, f"{text} (offboard-loss timeout)", warnings,
                            parameter="COM_OF_LOSS_T")
    return ParamVerdict(ParamCheck.PASSED, "no parameters to check", parameter="")
#: PX4 needs setpoints for more than 1 s before it accepts OFFBOARD.
PX4_MIN_PRESTREAM_S = 1.0
HEARTBEAT_PERIOD_S = 1.0      # MAVLink's nominal heartbeat rate is 1 Hz


_INF_ALLOWED = frozenset({"stopped_terminal_s", "tracking_error_max_m"})


@dataclass(frozen=True)
class SupervisorSettings:
    """Supervisor timing and policy (all times in seconds). Validated at construction."""

    autopilot: str = "px4"
    prestream_s: float = 1.2
    state_timeout_s: float = 0.2
    stale_hold_s: float = 1.0
    resume_after_stale: bool = True
    recover_s: float = 0.2
    heartbeat_timeout_s: float = 3.0
    bad_status_cycles: int = 10
    command_retry_s: float = 0.5
    mode_timeout_s: float = 5.0
    arm_timeout_s: float = 5.0
    handback_mode: str = "hold"
    handback_timeout_s: float = 5.0
    disarm_after_s: float = 2.0
    warning_interval_s: float = 10.0
    heartbeat_clock: str = "wall"
    # Preflight parameter check: require | warn | off; each parameter is asked up to
    # 1 + param_retries times, param_timeout_s apart.
    param_check: str = "require"
    param_timeout_s: float = 1.0
    param_retries: int = 2
    # STOPPED for this long (supervisor clock) is terminal (``Supervisor.terminal``): with
    # loop.exit_when_done the daemon exits. inf: never (a vehicle's daemon stays up).
    stopped_terminal_s: float = math.inf
    # Tracking failsafe (module docstring): the estimate this far (m) from the reference
    # position for this long (s) hands the vehicle back. inf: off.
    tracking_error_max_m: float = 3.0
    tracking_lost_s: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", float):
                inf_ok = f.name in _INF_ALLOWED
                if (
                    isinstance(value, bool)
                    or not isinstance(value, int | float)
                    or not (math.isfinite(value) or (inf_ok and value == math.inf))
                    or value <= 0
                ):
                    what = "a number > 0 (inf allowed)" if inf_ok else "a finite number > 0"
                    raise ValueError(
                        f"SupervisorSettings.{f.name}: must be {what}, got {value!r}"
                    )
            elif f.type in ("bool", bool) and not isinstance(value, bool):
                raise ValueError(
                    f"SupervisorSettings.{f.name}: must be true or false, got {value!r}"
                )
        for name in ("bad_status_cycles", "param_retries"):
            n = getattr(self, name)
            if isinstance(n, bool) or not isinstance(n, int) or n < 0:
                raise ValueError(
                    f"SupervisorSettings.{name}: must be an integer >= 0, got {n!r}"
                )
        for name, options in (("autopilot", AUTOPILOTS), ("handback_mode", HANDBACK_MODES),
                              ("param_check", PARAM_CHECKS),
                              ("heartbeat_clock", HEARTBEAT_CLOCKS)):
            if getattr(self, name) not in options:
                raise ValueError(
                    f"SupervisorSettings.{name}: must be one of {list(options)}, "
                    f"got {getattr(self, name)!r}"
                )
        if self.heartbeat_timeout_s <= HEARTBEAT_PERIOD_S:
            raise ValueError(
                f"SupervisorSettings.heartbeat_timeout_s: must be more than the "
                f"{HEARTBEAT_PERIOD_S:g} s between an autopilot's heartbeats, got "
                f"{self.heartbeat_timeout_s!r}"
            )
        if self.autopilot == "px4" and self.prestream_s <= PX4_MIN_PRESTREAM_S:
            raise ValueError(
                f"SupervisorSettings.prestream_s: PX4 needs > {PX4_MIN_PRESTREAM_S} s of "
                f"setpoints before OFFBOARD, got {self.prestream_s!r}"
            )

    @property
    def required_params(self) -> tuple[str, ...]:
        """The parameters to read before flying (none with ``param_check: off``)."""
        return () if self.param_check == "off" else REQUIRED_PARAMS[self.autopilot]

    @property
    def offboard_mode_name(self) -> str:
        return AUTOPILOTS[self.autopilot]

    @property
    def handback_command(self) -> Command:
        return HANDBACK_MODES[self.handback_mode]


@dataclass(slots=True)
class SupervisorInputs:
    """One cycle's view of the world. Ages in s; ``None`` = never received. A value: not
    changed once built (not frozen only because a frozen dataclass's ``__init__`` costs 2.5x,
    and one is built every cycle between the state sample and the setpoint).

    Non-finite ages, and ages beyond the timeout in magnitude (also negative: clock garbage),
    count as stale/lost (this never raises on bad numbers).

    * ``start_requested``: the operator's go; leaving IDLE needs it (default True: start as
      soon as the autopilot and the state are there).
    * ``in_offboard_mode``: the autopilot reports our offboard mode (PX4 OFFBOARD / ArduPilot
      GUIDED_NOGPS) in its heartbeat.
    * ``state_finite`` / ``covariance_valid``: validity of the latest state sample.
    * ``reset_counter``: the estimator's reset counter (ODOMETRY ``reset_counter``).
    * ``acked`` / ``rejected``: commands the autopilot accepted / rejected since the previous
      cycle.
    * ``takeoff_complete`` / ``mission_finished``: from the mission at ``Decision.mission_t_s``.
    * ``takeoff_refusal``: why a takeoff from the current estimate cannot be flown ("" when it
      can), e.g. the mission's start not above the vehicle: leaving IDLE is refused
      (STOPPED), and PREFLIGHT or ARMING hands back instead of taking off.
    """

    start_requested: bool = True
    heartbeat_age_s: float | None = None
    in_offboard_mode: bool = False
    armed: bool = False
    landed: bool = True
    state_age_s: float | None = None
    state_finite: bool = True
    covariance_valid: bool = True
    reset_counter: int | None = None
    controller_status: ControllerStatus = ControllerStatus.OK
    takeoff_complete: bool = False
    mission_finished: bool = False
    acked: frozenset[Command] = frozenset()
    rejected: frozenset[Command] = frozenset()
    tracking_error_m: float | None = None
    takeoff_refusal: str = ""


@dataclass(slots=True)
class Decision:
    """What to do this cycle (a value, not frozen for the same reason as SupervisorInputs).

    ``mission_t_s`` is the mission clock: s since TAKEOFF was entered, not counting time spent
    in HOLD (the clock pauses there so that a resumed mission continues where it was
    interrupted instead of jumping ahead); None before TAKEOFF and in DONE. The reference is
    ``mission.horizon(mission_t_s, dt, N)``. ``reanchor_reference`` asks to shift it by the
    estimator's position jump (``mission.shifted``) and ``reset_learners`` to reset the model
    learners; both are True for exactly the one cycle in which the reset was seen.
    """

    state: State
    setpoint: Setpoint
    command: Command | None
    events: tuple[Event, ...]
    reanchor_reference: bool = False
    reset_learners: bool = False
    mission_t_s: float | None = None
    controller_degraded: bool = False


_COMMANDING = frozenset(
    {
        State.PREFLIGHT,
        State.ARMING,
        State.TAKEOFF,
        State.MISSION,
        State.LANDING,
        State.HOLD,
        State.HANDBACK,
    }
)
_FLYING_OFFBOARD = frozenset({State.ARMING, State.TAKEOFF, State.MISSION, State.HOLD})
_TRACKING = frozenset({State.TAKEOFF, State.MISSION})
#: Armed since ARMING: a disarmed heartbeat here is a kill switch or an autopilot's doing.
_AIRBORNE = frozenset({State.TAKEOFF, State.MISSION, State.HOLD})


def _fresh(age_s: float | None, timeout_s: float) -> bool:
    """Age known, finite and within the timeout. A small negative age (sample stamped slightly
    ahead of the local clock) counts as fresh; beyond -timeout it is garbage (stale)."""
    return age_s is not None and math.isfinite(age_s) and abs(age_s) <= timeout_s


@dataclass
class _Transition:
    to: State
    kind: str
    severity: Severity
    message: str


@dataclass
class _Memory:
    """Mutable bookkeeping of the supervisor (one instance per flight)."""

    entered_s: float = 0.0
    last_now_s: float = -math.inf
    stale_since_s: float | None = None
    fresh_since_s: float | None = None
    hold_deadline_s: float = math.inf
    resume_to: State = State.MISSION
    mission_start_s: float | None = None
    paused_at_s: float | None = None
    bad_cycles: int = 0
    degraded: bool = False
    reset_counter: int | None = None
    cov_invalid: bool = False
    cov_reported: bool = False
    last_cov_event_s: float = -math.inf
    landed_armed_since_s: float | None = None
    diverged_since_s: float | None = None   # tracking error above its limit since
    param_verdict: ParamVerdict | None = None
    param_reported: bool = False
    refused: bool = False  # the flight was refused (parameter check): STOPPED never becomes DONE
    stop_reason: str = ""
    acked: set[Command] = field(default_factory=set)
    last_sent_s: dict[Command, float] = field(default_factory=dict)


class Supervisor:
    """The state machine. Call :meth:`update` once per cycle with a non-decreasing ``now_s``."""

    def __init__(self, settings: SupervisorSettings | None = None) -> None:
        self.settings = settings or SupervisorSettings()
        self._state = State.IDLE
        self._m = _Memory()
        # the transition rule of each state (looked up every cycle)
        self._from = {st: getattr(self, f"_from_{st.value}") for st in State}

    @property
    def state(self) -> State:
        return self._state

    # -- preflight parameter check --------------------------------------------------------------
    def set_param_check(self, values: dict) -> ParamVerdict:
        """Record the parameters read from the autopilot (name -> value, None = no answer);
        judged by :func:`judge_params`, acted on (events, gate, refusal) at the next update.
        The first verdict stands: later calls are ignored."""
        m = self._m
        if m.param_verdict is None:
            m.param_verdict = judge_params(self.settings.autopilot, dict(values))
        return m.param_verdict

    @property
    def param_check(self) -> ParamCheck:
        v = self._m.param_verdict
        return ParamCheck.PENDING if v is None else v.outcome

    @property
    def param_gate_open(self) -> bool:
        """True when the offboard mode may be requested and the vehicle armed."""
        if self.settings.param_check == "off":
            return True
        outcome = self.param_check
        return outcome is ParamCheck.PASSED or (
            outcome is ParamCheck.NO_ANSWER and self.settings.param_check == "warn"
        )

    @property
    def stop_reason(self) -> str:
        """``kind: message`` of the transition into STOPPED ("" before)."""
        return self._m.stop_reason

    @property
    def terminal(self) -> bool:
        """DONE, or STOPPED for at least ``stopped_terminal_s`` (as of the last update)."""
        if self._state is State.DONE:
            return True
        m = self._m
        return (
            self._state is State.STOPPED
            and m.last_now_s - m.entered_s >= self.settings.stopped_terminal_s
        )

    # -- the cycle ------------------------------------------------------------------------------
    def update(self, now_s: float, inputs: SupervisorInputs) -> Decision:
        """Advance one cycle at monotonic time ``now_s`` (s) and return what to do."""
        m = self._m
        if not math.isfinite(now_s) or now_s < m.last_now_s:
            raise ValueError(f"now_s: must be finite and non-decreasing, got {now_s!r}")
        m.last_now_s = now_s
        events: list[Event] = []
        reset = self._watch_estimator(now_s, inputs, events)
        if self._state not in (State.STOPPED, State.DONE):
            self._watch_covariance(now_s, inputs, events)
        self._watch_acks(now_s, inputs, events)
        self._watch_stale(now_s, inputs)
        self._watch_params(now_s, events)

        step = self._transition(now_s, inputs)
        if step is not None:
            self._enter(now_s, step, events)
        self._watch_controller(now_s, inputs, events)

        setpoint = self._setpoint(inputs)
        command = self._command(now_s, inputs)
        clock_s = now_s if m.paused_at_s is None else m.paused_at_s
        mission_t = None if m.mission_start_s is None else clock_s - m.mission_start_s
        return Decision(
            state=self._state,
            setpoint=setpoint,
            command=command,
            events=tuple(events),
            reanchor_reference=reset,
            reset_learners=reset,
            mission_t_s=mission_t,
            controller_degraded=m.degraded and self._state in _TRACKING,
        )

    # -- watchers (events without transitions) --------------------------------------------------
    def _watch_estimator(self, now_s: float, inp: SupervisorInputs, events: list[Event]) -> bool:
        m, counter = self._m, inp.reset_counter
        if counter is None:
            return False
        changed = m.reset_counter is not None and counter != m.reset_counter
        if changed:
            events.append(
                Event(
                    now_s,
                    "estimator_reset",
                    Severity.WARNING,
                    f"estimator reset (reset_counter {m.reset_counter} -> {counter}): "
                    "re-anchoring the reference and resetting the learners",
                )
            )
        m.reset_counter = counter
        return changed

    def _watch_covariance(self, now_s: float, inp: SupervisorInputs, events: list[Event]) -> None:
        m = self._m
        if not inp.covariance_valid and not m.cov_invalid:
            m.cov_invalid = True
            if now_s - m.last_cov_event_s >= self.settings.warning_interval_s:
                m.cov_reported, m.last_cov_event_s = True, now_s
                events.append(
                    Event(
                        now_s,
                        "covariance_invalid",
                        Severity.WARNING,
                        "state covariance invalid: flying with the conservative bound",
                    )
                )
        elif inp.covariance_valid and m.cov_invalid:
            m.cov_invalid = False
            if m.cov_reported:
                m.cov_reported = False
                events.append(
                    Event(now_s, "covariance_valid", Severity.INFO, "state covariance valid again")
                )

    def _watch_acks(self, now_s: float, inp: SupervisorInputs, events: list[Event]) -> None:
        if not (inp.acked or inp.rejected):    # (mostly: nothing new)
            return
        self._m.acked |= inp.acked
        for cmd in sorted(inp.rejected, key=lambda c: c.value):
            events.append(
                Event(
                    now_s,
                    "command_rejected",
                    Severity.WARNING,
                    f"autopilot rejected {cmd.value} in {self._state.name}; retrying every "
                    f"{self.settings.command_retry_s} s",
                )
            )

    def _watch_params(self, now_s: float, events: list[Event]) -> None:
        """Report the parameter verdict once. A refusal is reported by its transition."""
        m, v = self._m, self._m.param_verdict
        if v is None or m.param_reported or self.settings.param_check == "off":
            return
        if self._refuses(v):
            return
        m.param_reported = True
        if v.outcome is ParamCheck.NO_ANSWER:
            events.append(Event(now_s, "param_check_no_answer", Severity.ERROR,
                                f"parameter check: {v.message}; param_check is warn: flying "
                                "without it"))
        else:
            events.append(Event(now_s, "param_check_passed", Severity.INFO,
                                f"parameter check passed: {v.message}"))
        for w in v.warnings:
            events.append(Event(now_s, "param_warning", Severity.WARNING, w))

    def _refuses(self, v: ParamVerdict | None) -> bool:
        if v is None or self.settings.param_check == "off":
            return False
        return v.outcome is ParamCheck.FAILED or (
            v.outcome is ParamCheck.NO_ANSWER and self.settings.param_check == "require"
        )

    def _watch_stale(self, now_s: float, inp: SupervisorInputs) -> None:
        """Track since when the state has been stale (from the sample age when known)."""
        s, m = self.settings, self._m
        if _fresh(inp.state_age_s, s.state_timeout_s) and inp.state_finite:
            m.stale_since_s = None
            if m.fresh_since_s is None:
                m.fresh_since_s = now_s
            return
        m.fresh_since_s = None
        if m.stale_since_s is None:
            age = inp.state_age_s
            known = age is not None and math.isfinite(age) and inp.state_finite
            m.stale_since_s = now_s - age + s.state_timeout_s if known else now_s
            m.stale_since_s = min(m.stale_since_s, now_s)

    def _watch_controller(self, now_s: float, inp: SupervisorInputs, events: list[Event]) -> None:
        m = self._m
        if self._state not in _TRACKING:
            return
        if inp.controller_status is ControllerStatus.NOT_OK:
            m.bad_cycles += 1
            if m.bad_cycles > self.settings.bad_status_cycles and not m.degraded:
                m.degraded = True
                events.append(
                    Event(
                        now_s,
                        "controller_degraded",
                        Severity.ERROR,
                        f"controller status not OK for {m.bad_cycles} consecutive cycles: "
                        "streaming a level hover setpoint",
                    )
                )
        else:
            m.bad_cycles = 0
            if m.degraded:
                m.degraded = False
                events.append(
                    Event(
                        now_s,
                        "controller_recovered",
                        Severity.INFO,
                        f"controller status {inp.controller_status.value}: back to the controller",
                    )
                )

    # -- transitions ----------------------------------------------------------------------------
    def _transition(self, now_s: float, inp: SupervisorInputs) -> _Transition | None:
        s, m, st = self.settings, self._m, self._state
        hb_ok = _fresh(inp.heartbeat_age_s, s.heartbeat_timeout_s)
        state_ok = m.stale_since_s is None
        elapsed = now_s - m.entered_s
        mode = s.offboard_mode_name

        if st in _COMMANDING and not hb_ok:
            return _Transition(
                State.STOPPED,
                "heartbeat_lost",
                Severity.CRITICAL,
                f"autopilot heartbeat lost (age {inp.heartbeat_age_s} s > "
                f"{s.heartbeat_timeout_s} s): stopped commanding",
            )
        if st in _FLYING_OFFBOARD and not inp.in_offboard_mode:
            return _Transition(
                State.STOPPED,
                "pilot_took_over",
                Severity.WARNING,
                f"pilot took over: autopilot left {mode} in {st.name}; stopped commanding",
            )
        if st in _AIRBORNE and not inp.armed:
            return _Transition(
                State.STOPPED,
                "disarmed_in_flight",
                Severity.CRITICAL,
                f"the autopilot reports disarmed in {st.name} (kill switch, auto-disarm or "
                "an autopilot failsafe): stopped commanding",
            )
        if st in _TRACKING and state_ok:
            lost = self._tracking_lost(now_s, inp.tracking_error_m)
            if lost is not None:
                return lost
        if st in (State.PREFLIGHT, State.ARMING) and state_ok and inp.takeoff_refusal:
            # the mode was requested: hand back instead of taking off (IDLE refuses outright)
            return self._to_handback("takeoff_refused",
                                     f"refusing to take off: {inp.takeoff_refusal}")
        return self._from[st](now_s, inp, hb_ok, state_ok, elapsed)

    def _tracking_lost(self, now_s: float, error_m: float | None) -> _Transition | None:
        """The tracking failsafe: HANDBACK once the error has stayed above its limit for
        ``tracking_lost_s`` (None, non-finite or within the limit: the timer restarts)."""
        s, m = self.settings, self._m
        if error_m is None or not math.isfinite(error_m) or error_m <= s.tracking_error_max_m:
            m.diverged_since_s = None
            return None
        if m.diverged_since_s is None:
            m.diverged_since_s = now_s
        if now_s - m.diverged_since_s < s.tracking_lost_s:
            return None
        return self._to_handback(
            "tracking_lost",
            f"tracking lost: the estimate is {error_m:.2f} m from the reference (limit "
            f"{s.tracking_error_max_m:g} m) for {now_s - m.diverged_since_s:.2f} s in "
            f"{self._state.name}")

    def _from_idle(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        s, v = self.settings, self._m.param_verdict
        if self._refuses(v):
            self._m.refused = True
            self._m.param_reported = True
            if v.outcome is ParamCheck.FAILED:
                return _Transition(State.STOPPED, "param_check_failed", Severity.ERROR,
                                   f"refusing to fly: {v.message}")
            return _Transition(State.STOPPED, "param_check_no_answer", Severity.ERROR,
                               f"refusing to fly: {v.message} (param_check is require; "
                               "check the link or set supervisor.param_check: warn)")
        if hb_ok and state_ok and inp.start_requested and self.param_gate_open:
            if inp.takeoff_refusal:
                self._m.refused = True
                return _Transition(State.STOPPED, "takeoff_refused", Severity.ERROR,
                                   f"refusing to fly: {inp.takeoff_refusal}")
            return _Transition(
                State.PREFLIGHT,
                "preflight",
                Severity.INFO,
                f"autopilot and state present: streaming setpoints for "
                f"{s.prestream_s} s before requesting {s.offboard_mode_name}",
            )
        return None

    def _from_preflight(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        s = self.settings
        if not state_ok:
            return _Transition(
                State.IDLE, "state_stale", Severity.WARNING, "state stale before takeoff: waiting"
            )
        if inp.in_offboard_mode and elapsed > s.prestream_s:
            return _Transition(
                State.ARMING, "offboard_engaged", Severity.INFO, f"{s.offboard_mode_name} engaged"
            )
        if elapsed > s.prestream_s + s.mode_timeout_s:
            return _Transition(
                State.STOPPED,
                "mode_refused",
                Severity.ERROR,
                f"autopilot did not enter {s.offboard_mode_name} within {s.mode_timeout_s} s",
            )
        return None

    def _from_arming(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        s = self.settings
        if not state_ok:
            return self._to_handback("state_stale", "state stale while arming")
        if inp.armed:
            return _Transition(State.TAKEOFF, "armed", Severity.INFO, "armed: taking off")
        if elapsed > s.arm_timeout_s:
            return self._to_handback("arm_refused", f"not armed within {s.arm_timeout_s} s")
        return None

    def _from_takeoff(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        if not state_ok:
            return self._to_hold(now_s, inp)
        if inp.takeoff_complete:
            return _Transition(State.MISSION, "takeoff_complete", Severity.INFO, "mission started")
        return None

    def _from_mission(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        if not state_ok:
            return self._to_hold(now_s, inp)
        if inp.mission_finished:
            return _Transition(
                State.LANDING, "mission_finished", Severity.INFO, "mission finished: landing"
            )
        return None

    def _from_hold(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        s, m = self.settings, self._m
        recovered = m.fresh_since_s is not None and now_s - m.fresh_since_s >= s.recover_s
        if state_ok and recovered and s.resume_after_stale:
            return _Transition(
                m.resume_to,
                "state_recovered",
                Severity.INFO,
                f"state fresh again for {s.recover_s} s after {elapsed:.3f} s of hold: "
                f"resuming {m.resume_to.name}",
            )
        if now_s >= m.hold_deadline_s:
            return self._to_handback(
                "hold_timeout",
                f"state stale since {m.hold_deadline_s - s.stale_hold_s:.3f} s "
                f"(hold limit {s.stale_hold_s} s)",
            )
        return None

    def _from_landing(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        if inp.landed and not inp.armed:
            return _Transition(
                State.STOPPED,
                "mission_complete",
                Severity.INFO,
                "landed and disarmed: mission complete, stopped commanding",
            )
        return None

    def _from_handback(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        s, m = self.settings, self._m
        cmd = s.handback_command
        if cmd in m.acked or not inp.in_offboard_mode:
            how = "acknowledged" if cmd in m.acked else "autopilot changed mode"
            return _Transition(
                State.STOPPED,
                "handback_complete",
                Severity.WARNING,
                f"hand-back ({cmd.value}) complete: {how}; stopped commanding",
            )
        if elapsed > s.handback_timeout_s:
            return _Transition(
                State.STOPPED,
                "handback_timeout",
                Severity.CRITICAL,
                f"hand-back ({cmd.value}) not confirmed within {s.handback_timeout_s} s: "
                "stopped commanding (autopilot offboard-loss failsafe applies)",
            )
        return None

    def _from_stopped(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        if hb_ok and inp.landed and not inp.armed and not self._m.refused:
            return _Transition(State.DONE, "done", Severity.INFO, "vehicle landed and disarmed")
        return None

    def _from_done(self, now_s, inp, hb_ok, state_ok, elapsed) -> _Transition | None:
        return None

    def _to_hold(self, now_s: float, inp: SupervisorInputs) -> _Transition:
        s, m = self.settings, self._m
        since = now_s if m.stale_since_s is None else m.stale_since_s
        # Measured from when the state went stale (not from this cycle): bounded hand-back time.
        m.hold_deadline_s = since + s.stale_hold_s
        m.resume_to = self._state
        why = f"state stale or invalid (age {inp.state_age_s} s, finite {inp.state_finite})"
        if now_s >= m.hold_deadline_s:  # one cycle gap longer than the whole hold
            return self._to_handback("state_stale", f"{why} for more than {s.stale_hold_s} s")
        return _Transition(
            State.HOLD,
            "state_stale",
            Severity.ERROR,
            f"{why} in {self._state.name}: holding level hover for at most {s.stale_hold_s} s",
        )

    def _to_handback(self, kind: str, why: str) -> _Transition:
        cmd = self.settings.handback_command
        return _Transition(
            State.HANDBACK, kind, Severity.CRITICAL, f"{why}: handing back ({cmd.value})"
        )

    def _enter(self, now_s: float, step: _Transition, events: list[Event]) -> None:
        m, previous = self._m, self._state
        events.append(
            Event(
                now_s,
                step.kind,
                step.severity,
                f"{previous.name} -> {step.to.name}: {step.message}",
                from_state=previous,
                to_state=step.to,
            )
        )
        self._state = step.to
        m.entered_s = now_s
        if step.to is State.STOPPED:
            m.stop_reason = f"{step.kind}: {step.message}"
        m.acked.clear()
        m.landed_armed_since_s = None
        if step.to not in _TRACKING:       # TAKEOFF -> MISSION keeps a divergence running
            m.diverged_since_s = None
        if step.to is State.TAKEOFF and previous is State.ARMING:
            m.mission_start_s = now_s
            m.bad_cycles, m.degraded = 0, False
        if step.to is State.HOLD:
            m.paused_at_s = now_s
        elif previous is State.HOLD and step.to in _TRACKING:
            if m.mission_start_s is not None and m.paused_at_s is not None:
                m.mission_start_s += now_s - m.paused_at_s
            m.paused_at_s = None
        if step.to is State.DONE:
            m.mission_start_s = None

    # -- outputs --------------------------------------------------------------------------------
    def _setpoint(self, inp: SupervisorInputs) -> Setpoint:
        st = self._state
        if st in (State.PREFLIGHT, State.ARMING):
            return Setpoint.NEUTRAL
        if st in _TRACKING:
            return Setpoint.HOVER_LEVEL if self._m.degraded else Setpoint.CONTROLLER
        if st in (State.HOLD, State.HANDBACK):
            return Setpoint.HOVER_LEVEL
        if st is State.LANDING and inp.in_offboard_mode:
            # Until the autopilot's LAND takes over: hold the mission's end point.
            return Setpoint.CONTROLLER if self._m.stale_since_s is None else Setpoint.HOVER_LEVEL
        return Setpoint.NONE

    def _command(self, now_s: float, inp: SupervisorInputs) -> Command | None:
        s, m, st = self.settings, self._m, self._state
        wanted: Command | None = None
        if st is State.PREFLIGHT:
            if now_s - m.entered_s > s.prestream_s and not inp.in_offboard_mode:
                wanted = Command.SET_MODE_OFFBOARD
        elif st is State.ARMING:
            wanted = None if inp.armed else Command.ARM
        elif st is State.HANDBACK:
            wanted = s.handback_command
        elif st is State.LANDING:
            if inp.in_offboard_mode and Command.LAND not in m.acked:
                wanted = Command.LAND
            elif inp.landed and inp.armed:
                if m.landed_armed_since_s is None:
                    m.landed_armed_since_s = now_s
                if now_s - m.landed_armed_since_s >= s.disarm_after_s:
                    wanted = Command.DISARM
            else:
                m.landed_armed_since_s = None
        if wanted is None or wanted in m.acked:
            return None
        if wanted in (Command.SET_MODE_OFFBOARD, Command.ARM) and not self.param_gate_open:
            return None  # never reached (IDLE holds until the gate opens): defence in depth
        last = m.last_sent_s.get(wanted)
        if last is not None and now_s - last < s.command_retry_s:
            return None
        m.last_sent_s[wanted] = now_s
        return wanted
