"""YAML -> validated, frozen settings (DESIGN.md section 1).

One file configures the daemon: ``vehicle``, ``link``, ``controller``, ``constraints``,
``adaptation``, ``mission``, ``supervisor``, ``telemetry``, ``persistence``, ``log``, ``loop``.
The service-level sections are pydantic models (unknown keys refused); sections that map onto
the pure layers' dataclasses (adaptation, supervisor, telemetry, measurement noise, mission)
are passed to those dataclasses' own validation. Any mistake raises ``ConfigError`` whose one
line names the field path and the bad value, e.g.
``controller.alpha: must be in (0, 0.5), got 2.0``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from repc_companion.adaptation.settings import (
    AdaptationSettings,
    ISSGPRSettings,
    LWPRSettings,
    ObserverSettings,
)
from repc_companion.control.constraints import Polytope
from repc_companion.control.settings import MODES, EPCSettings
from repc_companion.mission import Mission, mission_from_dict
from repc_companion.service.supervisor import SupervisorSettings
from repc_companion.telemetry.settings import TelemetrySettings
from repc_companion.vehicle import (
    HEXAROTOR_3_46KG,
    QUADROTOR_0_79KG,
    QuadrotorTranslational,
    QuadrotorTranslationalLag,
    ThrustCurve,
    VehicleParams,
)


class ConfigError(Exception):
    """A configuration mistake: one line naming the field and the value."""


VEHICLES = {"quadrotor_0_79kg": QUADROTOR_0_79KG, "hexarotor_3_46kg": HEXAROTOR_3_46KG}


class _Section(BaseModel):
    # NaN and inf are no value of any of these settings (NaN passes every bound test)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class VehicleSection(_Section):
    id: str = Field("vehicle1", pattern=r"^[A-Za-z0-9_\-]+$")
    params: Literal["quadrotor_0_79kg", "hexarotor_3_46kg"] = "quadrotor_0_79kg"
    mass_kg: float | None = Field(None, gt=0)
    hover_throttle: float | None = Field(None, gt=0, lt=1)
    thr_mdl_fac: float | None = Field(None, ge=0, le=1)
    tilt_max_deg: float | None = Field(None, gt=0, lt=80)
    yaw_deg: float = Field(0.0, ge=-360, le=360)
    # Time constant of the autopilot's thrust-vector response (attitude loop + motors). With a
    # value the controller's model carries it as three more states (n = 9,
    # QuadrotorTranslationalLag); null gives DESIGN.md's n = 6 model.
    attitude_lag_s: float | None = Field(0.15, gt=0, le=2.0)


class LinkSection(_Section):
    url: str = "udpin:127.0.0.1:14540"
    source_system: int = Field(1, ge=1, le=255)
    source_component: int = Field(191, ge=1, le=255)
    target_system: int | None = Field(None, ge=1, le=255)
    signing_key: str | None = None
    # Requested rate of the state message (ODOMETRY or LOCAL_POSITION_NED, per state_source);
    # with loop.trigger "state" (a cycle per sample) it must be loop.rate_hz.
    odometry_rate_hz: float = Field(100.0, gt=0, le=1000)
    noise: dict[str, Any] = Field(default_factory=dict)
    # The position source's own report (a VIO or motion-capture bridge on the vehicle's
    # MAVLink network; MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY = 197): its ODOMETRY, or its
    # VISION_POSITION_ESTIMATE (+ VISION_SPEED_ESTIMATE). When one from that component (of
    # vo_system_id; None: the autopilot's system) is at most vo_max_age_s old, the
    # measurement noise V comes from it (link/position_source.py, link/measurement_noise.py);
    # otherwise from the autopilot's covariance. vo_component_id 0 turns it off.
    vo_component_id: int = Field(197, ge=0, le=255)
    vo_system_id: int | None = Field(None, ge=1, le=255)
    vo_max_age_s: float = Field(0.2, gt=0)
    # Where the controller's state comes from: "odometry" (ODOMETRY, PX4), "local_position"
    # (LOCAL_POSITION_NED + ATTITUDE_QUATERNION + EKF_STATUS_REPORT [+ LOCAL_POSITION_NED_COV],
    # ArduPilot), "auto" (by supervisor.autopilot). See link/state_source.py.
    state_source: Literal["auto", "odometry", "local_position"] = "auto"
    # The LOCAL_POSITION_NED assembly: EKF normalized variance -> SI mapping, ages, reset
    # threshold, stream rates (link.state_source.LocalPositionMapping; units in the names).
    local_position: dict[str, Any] = Field(default_factory=dict)


class ControllerSection(_Section):
    mode: str = "robust-epc"
    horizon: int = Field(25, ge=2, le=200)
    q: list[float] = [10.0, 10.0, 10.0, 1.0, 1.0, 1.0]
    r: list[float] = [0.5, 0.5, 0.5]
    alpha: float = 0.001
    # "box": the paper's eq. 7-9 (chi2_n quantile per axis). "marginal" (beyond the paper): the
    # scalar normal quantile per half-plane row, less conservative; it also budgets the offset
    # of eq. 19's projection along the horizon (tests/control/BUGS.md #15).
    tightening: Literal["box", "marginal"] = "box"
    # Terminal weight: "dare" (the infinite-horizon LQR cost-to-go, so the unconstrained MPC
    # equals the LQR whatever the horizon; the paper matches weights per horizon instead) or
    # "stage" (Q, eq. 11 literally).
    terminal: Literal["dare", "stage"] = "dare"
    # "monotone": bounds never shrink along the horizon (no credit for future measurements
    # in the state rows; see EPCSettings.tube); "paper": eq. 3 literally.
    tube: Literal["monotone", "anchored", "paper"] = "anchored"
    # Feed the reference's acceleration forward (the cost is centred on the input that flies
    # the reference, within the velocity limits) instead of on hover + u_c at every stage.
    feedforward: bool = True
    # W's level: unmodelled acceleration per period, one for all axes or [north, east, down]
    # (`repc-companion fit-process-noise LOG` measures it on a flight).
    process_noise_accel_m_s2: float | list[float] = 0.5
    fixed_delta_x: list[float] | None = None
    capacity: int = Field(300, ge=1, le=10000)
    intermediate_horizon: int = Field(10, ge=2, le=200)
    repair_iterations: int = Field(4, ge=0, le=50)
    solver_backend: Literal["daqp", "osqp"] = "daqp"
    online_backend: Literal["daqp", "osqp"] = "daqp"

    @field_validator("mode")
    @classmethod
    def _mode(cls, v):
        if v not in MODES:
            raise ValueError(f"must be one of {', '.join(MODES)}")
        return v

    @field_validator("process_noise_accel_m_s2")
    @classmethod
    def _process_noise(cls, v):
        vals = [v] if isinstance(v, float | int) else list(v)
        if len(vals) not in (1, 3) or not all(math.isfinite(x) and x >= 0 for x in vals):
            raise ValueError("must be a finite level >= 0, or three of them [north, east, down]")
        return v

    def process_noise_levels_m_s2(self) -> np.ndarray:
        """W's level per axis (north, east, down), shape (3,)."""
        return np.broadcast_to(np.asarray(self.process_noise_accel_m_s2, float), (3,)).copy()


class ConstraintsSection(_Section):
    vel_max_m_s: list[float] = [2.0, 2.0, 1.5]

    @field_validator("vel_max_m_s")
    @classmethod
    def _vel(cls, v):
        if len(v) != 3 or not all(math.isfinite(x) and x > 0 for x in v):
            raise ValueError("must be three positive numbers (north, east, down)")
        return v


class TakeoffSection(_Section):
    """The climb from where the vehicle stands to the mission's start (flown by the controller)."""

    climb_speed_m_s: float = Field(0.8, gt=0, le=5)
    accel_m_s2: float = Field(0.5, gt=0, le=10)
    hover_s: float = Field(1.0, ge=0)


class PersistenceSection(_Section):
    state_dir: str = "./state"
    # a file name in state_dir (no directory part: the file is moved aside when unreadable)
    database_file: str = "experience_db.json"
    save_period_s: float = Field(30.0, gt=0)        # importances and hit counts
    save_after_change_s: float = Field(1.0, gt=0)   # an entry added or evicted: saved this soon
    load: bool = True

    @field_validator("database_file")
    @classmethod
    def _file_name(cls, v):
        if v in ("", ".", "..") or "/" in v or "\\" in v:
            raise ValueError("must be a file name (no directory: the file lives in "
                             "persistence.state_dir)")
        return v


class LogSection(_Section):
    path: str | None = None
    # A non-empty file at ``path`` (the previous run's, or one a crash left) is renamed to
    # <stem>-<UTC time>.mcap at start, never overwritten; the newest ``keep`` of those stay
    # (0: all). service/logfiles.py.
    keep: int = Field(20, ge=0)
    # The writer closes its chunk and writes it out this often (what a crash of the daemon
    # can lose), and fsyncs the file this often (what a power loss can lose; 0: every flush).
    flush_period_s: float = Field(1.0, gt=0, le=60)
    fsync_period_s: float = Field(5.0, ge=0, le=3600)


class LoopSection(_Section):
    rate_hz: float = Field(100.0, gt=0, le=1000)
    trigger: Literal["deadline", "state"] = "deadline"
    # trigger "state": a cycle runs when a state sample arrives, and at the latest this long
    # after the previous one (supervision and fallback setpoints when samples stop). In
    # lockstep SITL keep it long: every setpoint advances the plant by one step.
    state_timeout_s: float = Field(0.25, gt=0, le=1.0)
    deadline_miss_ms: float = Field(5.0, gt=0)
    duration_s: float | None = Field(None, gt=0)
    exit_when_done: bool = True
    # The operator's go. "auto": fly as soon as the autopilot and a state are there (SITL).
    # "on_arm": nothing is commanded until the pilot arms the vehicle (on the ground, in a
    # manual mode); then the daemon streams setpoints, requests the offboard mode and flies.
    start: Literal["auto", "on_arm"] = "auto"
    # SCHED_FIFO priority of the control loop's thread (1-99; keep it below the kernel's IRQ
    # threads at 50). 0: leave the scheduling as the process was started (systemd's
    # CPUSchedulingPolicy=fifo in systemd/repc-companion.service already makes it real-time).
    # Without the right (root, CAP_SYS_NICE or an RLIMIT_RTPRIO) the loop runs as before and
    # says so in an event.
    realtime_priority: int = Field(0, ge=0, le=99)
    # The quiet window (service/quiet.py): the telemetry and flight-log threads start no new
    # item from this long before the next state sample (or deadline) is due until the
    # setpoint is out, so that the cycle never waits for them to hand back the interpreter.
    # 0: no window.
    quiet_guard_ms: float = Field(1.5, ge=0, le=20)
    # Lockstep SITL only (the demo and evaluate set 1): a new controller's solve is merged
    # exactly this many cycles after the cycle that asked for it, waited for if need be, so a
    # seeded flight does not depend on the machine's load (service/worker.py). 0: merged as
    # soon as it is solved, never waited for (a vehicle: the loop must not wait on a solver).
    solve_latency_cycles: int = Field(0, ge=0, le=100)


class _Root(_Section):
    vehicle: VehicleSection = VehicleSection()
    link: LinkSection = LinkSection()
    controller: ControllerSection = ControllerSection()
    constraints: ConstraintsSection = ConstraintsSection()
    adaptation: dict[str, Any] = Field(default_factory=dict)
    mission: dict[str, Any] = Field(default_factory=lambda: {
        "type": "hover", "pos_ned_m": [0.0, 0.0, -1.0], "duration_s": 10.0})
    takeoff: TakeoffSection = TakeoffSection()
    supervisor: dict[str, Any] = Field(default_factory=dict)
    telemetry: dict[str, Any] = Field(default_factory=dict)
    persistence: PersistenceSection = PersistenceSection()
    log: LogSection = LogSection()
    loop: LoopSection = LoopSection()


@dataclass(frozen=True)
class Settings:
    """Everything the daemon needs, validated. Arrays are numpy (read-only by convention)."""

    raw: dict
    vehicle: VehicleSection
    vehicle_params: VehicleParams
    model: QuadrotorTranslational   # or QuadrotorTranslationalLag (n = 9)
    link: LinkSection
    noise: Any  # link.measurement_noise.NoiseMapping
    mode: str
    controller: EPCSettings
    adaptation: AdaptationSettings
    mission: Mission
    takeoff: TakeoffSection
    supervisor: SupervisorSettings
    telemetry: TelemetrySettings
    persistence: PersistenceSection
    log: LogSection
    loop: LoopSection
    local_position: Any = None  # link.state_source.LocalPositionMapping (link.local_position)
    constraints: ConstraintsSection = dataclasses.field(default_factory=ConstraintsSection)

    @property
    def database_path(self) -> Path:
        return Path(self.persistence.state_dir) / self.persistence.database_file

    @property
    def yaw_rad(self) -> float:
        return math.radians(self.vehicle.yaw_deg)

    def flight_config(self) -> dict:
        """The settings file's mapping with the constraints in effect filled in (the
        defaults included): what a flight log records of the flight's settings."""
        return {**self.raw, "constraints": self.constraints.model_dump()}


#: Settings that are gone, and what to use instead.
REMOVED = {"link.max_state_age_s": "it was never applied; supervisor.state_timeout_s bounds "
                                   "the state's age"}


def _pydantic_message(exc: ValidationError) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        if loc in REMOVED:
            return f"{loc}: no longer a setting ({REMOVED[loc]}), got {err.get('input')!r}"
        return f"{loc}: unknown setting (got {err.get('input')!r})"
    return f"{loc}: {msg}, got {err.get('input')!r}"


def _scalar_error(hint, value) -> str | None:
    """Why ``value`` does not fit a field annotated ``bool``, ``int``, ``float`` or ``str``
    (None when it does, or for any other annotation: the dataclass checks those). Strict: a
    quoted "false" is not a bool (Python's ``bool("false")`` is True), 5.0 not an int."""
    if hint is bool:
        return None if isinstance(value, bool) else "must be true or false"
    if hint is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else \
            "must be an integer"
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return "must be a number"
        return "must be a number, not NaN" if math.isnan(value) else None
    if hint is str:
        return None if isinstance(value, str) else "must be a string"
    return None


def dataclass_from_dict(cls, data: Any, path: str, nested: dict | None = None):
    """Build the frozen dataclass ``cls`` from a mapping, refusing unknown keys and values of
    the wrong scalar type; errors name ``path.field``. ``nested`` maps a field name to its
    own dataclass type."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: must be a mapping, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{path}.{unknown[0]}: unknown setting (got {data[unknown[0]]!r})")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for k, v in data.items():
        why = _scalar_error(hints.get(k), v)
        if why is not None:
            raise ConfigError(f"{path}.{k}: {why}, got {v!r}")
        if nested and k in nested:
            kwargs[k] = dataclass_from_dict(nested[k], v, f"{path}.{k}")
        elif isinstance(v, list):
            kwargs[k] = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        else:
            kwargs[k] = v
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        text = str(exc)
        for prefix in (path.split(".")[-1], cls.__name__):   # "SupervisorSettings.x: ..."
            if text.startswith(prefix + "."):
                text = text[len(prefix) + 1:]
        raise ConfigError(f"{path}.{text}" if not text.startswith(path) else text) from None


def _vehicle_params(v: VehicleSection) -> VehicleParams:
    base = VEHICLES[v.params]
    mass = v.mass_kg or base.mass_kg
    curve = base.thrust_curve
    hover = v.hover_throttle if v.hover_throttle is not None else curve.hover_throttle
    fac = v.thr_mdl_fac if v.thr_mdl_fac is not None else curve.thr_mdl_fac
    try:
        new_curve = ThrustCurve(hover_throttle=hover, mass_kg=mass, thr_mdl_fac=fac)
        if not base.t_min_n < new_curve.hover_thrust_n:
            raise ConfigError(
                f"vehicle.mass_kg: {mass:g} kg weighs {new_curve.hover_thrust_n:.4g} N, not "
                f"more than the minimum thrust of vehicle.params {v.params!r} "
                f"({base.t_min_n:g} N): too light for that airframe")
        return dataclasses.replace(
            base, mass_kg=mass, thrust_curve=new_curve,
            tilt_max_rad=math.radians(v.tilt_max_deg) if v.tilt_max_deg else base.tilt_max_rad)
    except ValueError as exc:
        raise ConfigError(f"vehicle: {exc}") from None


def _check_climb_authority(params: VehicleParams, v: VehicleSection,
                           takeoff: TakeoffSection) -> None:
    """Full thrust must lift the vehicle faster than the take-off's acceleration (a hover
    throttle near 1 leaves nothing to climb or to hold a gust with)."""
    climb = params.t_max_n / params.mass_kg - params.gravity_m_s2
    if climb < takeoff.accel_m_s2:
        raise ConfigError(
            f"vehicle.hover_throttle: {params.thrust_curve.hover_throttle:g} at "
            f"{params.mass_kg:g} kg leaves {climb:.3g} m/s^2 of climb (full thrust / mass - "
            f"g), less than takeoff.accel_m_s2 {takeoff.accel_m_s2:g}: the vehicle is too "
            f"heavy for its motors")


def _check_state_rate(link: LinkSection, loop: LoopSection) -> None:
    """With a cycle per state sample, the samples come at the controller's rate, and the
    fallback cycle waits longer than one sample period."""
    if loop.trigger != "state":
        return
    if not math.isclose(link.odometry_rate_hz, loop.rate_hz, rel_tol=1e-9):
        raise ConfigError(
            f"link.odometry_rate_hz: must be loop.rate_hz ({loop.rate_hz:g}) with loop.trigger "
            f"'state' (a cycle per sample; the controller's model steps 1/loop.rate_hz), got "
            f"{link.odometry_rate_hz:g}")
    if loop.state_timeout_s <= 1.0 / loop.rate_hz:
        raise ConfigError(
            f"loop.state_timeout_s: must be more than one sample period "
            f"({1.0 / loop.rate_hz:g} s) with loop.trigger 'state' (else the fallback cycle "
            f"runs before every sample), got {loop.state_timeout_s:g}")


def _pad_translational(values, n: int):
    """Weights and fixed bounds may be given for the six translational states [p, v]; the lag
    model's thrust-acceleration states then get zero (no weight, no state constraint). Any
    other length is passed on (EPCSettings names the field if it is wrong)."""
    if values is None or len(values) != 6:
        return values
    return list(values) + [0.0] * (n - 6)


def controller_settings(c: ControllerSection, k: ConstraintsSection, params: VehicleParams,
                        dt_s: float, n: int = 6) -> EPCSettings:
    """The EPC settings of a quadrotor: velocity box, DESIGN.md section 3 input box, W from
    an unmodelled-acceleration level, C = [I_6 0] (position and velocity measured). With the
    lag model (n = 9) the thrust-acceleration states get zero weight and a small W."""
    lo, hi = params.input_bounds_ned_m_s2()
    vn, ve, vd = k.vel_max_m_s
    labels = ("pn", "pe", "pd", "vn", "ve", "vd", "an", "ae", "ad")[:n]
    xc = Polytope.box(n, {3: (-vn, vn), 4: (-ve, ve), 5: (-vd, vd)}, labels=labels)
    uc = Polytope.box(3, {i: (lo[i], hi[i]) for i in range(3)}, labels=("un", "ue", "ud"))
    sa = c.process_noise_levels_m_s2() * dt_s                  # (3,) per axis
    w = np.diag(np.concatenate([(0.5 * sa * dt_s) ** 2, sa ** 2,
                                ((0.2 * sa / dt_s) ** 2 * dt_s)[: n - 6]]))
    q = _pad_translational(c.q, n)
    fixed_dx = _pad_translational(c.fixed_delta_x, n)
    if c.mode == "fixed-bound" and c.fixed_delta_x is None:
        raise ConfigError("controller.fixed_delta_x: required for mode fixed-bound, got None")
    try:
        base = EPCSettings(
            n=n, m=3, state_constraints=xc, input_constraints=uc, q=q, r=c.r,
            horizon=c.horizon, dt_s=dt_s, alpha=c.alpha, tightening=c.tightening,
            terminal=c.terminal, tube=c.tube, feedforward=c.feedforward,
            process_noise=w, meas_matrix=np.eye(n)[:6],
            meas_noise=np.diag([0.02**2] * 3 + [0.05**2] * 3),
            fixed_delta_x=fixed_dx,
            uncertainty="fixed" if c.mode == "fixed-bound" else "belief",
            capacity=c.capacity, intermediate_horizon=c.intermediate_horizon,
            repair_iterations=c.repair_iterations, solver_backend=c.solver_backend,
            online_backend=c.online_backend, solve_mode="worker")
        return base.for_mode(c.mode, **({"online_backend": c.online_backend}
                                        if c.mode == "rmpc" else {}))
    except ValueError as exc:
        raise ConfigError(f"controller.{exc}") from None


def _lag_inputs(adaptation: dict, n: int) -> dict:
    """The learners' length scales are given for (p, v, u) (9 inputs); the lag model adds the
    thrust-acceleration states, which the learners ignore (length scale inf)."""
    if n == 6:
        return adaptation
    out = dict(adaptation)
    for kind, cls in (("lwpr", LWPRSettings), ("issgpr", ISSGPRSettings)):
        sub = out.get(kind) or {}
        if not isinstance(sub, dict):
            raise ConfigError(f"adaptation.{kind}: must be a mapping, got {sub!r}")
        sub = dict(sub)
        ls = sub.get("length_scales", cls().length_scales)
        if not isinstance(ls, (list, tuple)) or len(ls) != 9:
            raise ConfigError(f"adaptation.{kind}.length_scales: must be 9 numbers (position, "
                              f"velocity and input, 3 each), got {ls!r}")
        sub["length_scales"] = list(ls[:6]) + [math.inf] * (n - 6) + list(ls[6:])
        out[kind] = sub
    return out


def _check_adaptation(adapt: AdaptationSettings, model, dt_s: float) -> None:
    """What only building the learners checks (an input size per learner input, the
    filter's cutoff below Nyquist at the loop's period), at load time: the daemon builds them
    at start-up, and check-config must refuse what it would refuse."""
    from repc_companion.adaptation import make_adaptation

    try:
        make_adaptation(adapt, model, dt_s)
    except ValueError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith("adaptation.") else f"adaptation.{msg}") \
            from None


def build_settings(raw: dict) -> Settings:
    """Validate a parsed YAML mapping into ``Settings``."""
    from repc_companion.link.measurement_noise import NoiseMapping
    from repc_companion.link.state_source import LocalPositionMapping

    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"config: the top level must be a mapping, got {type(raw).__name__}")
    try:
        root = _Root.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(_pydantic_message(exc)) from None
    params = _vehicle_params(root.vehicle)
    _check_climb_authority(params, root.vehicle, root.takeoff)
    _check_state_rate(root.link, root.loop)
    dt_s = 1.0 / root.loop.rate_hz
    lag = root.vehicle.attitude_lag_s
    model = QuadrotorTranslational(params) if lag is None else \
        QuadrotorTranslationalLag(params, lag_s=lag)
    ctrl = controller_settings(root.controller, root.constraints, params, dt_s, model.n)
    adapt = dataclass_from_dict(AdaptationSettings, _lag_inputs(root.adaptation, model.n),
                                "adaptation", {"observer": ObserverSettings,
                                               "lwpr": LWPRSettings, "issgpr": ISSGPRSettings})
    _check_adaptation(adapt, model, dt_s)
    sup = dataclass_from_dict(SupervisorSettings, root.supervisor, "supervisor")
    if sup.heartbeat_clock == "autopilot" and root.loop.trigger != "state":
        # The autopilot clock is the state samples' time: only a state-triggered loop has it.
        raise ConfigError(f"supervisor.heartbeat_clock: 'autopilot' needs loop.trigger 'state', "
                          f"got loop.trigger {root.loop.trigger!r}")
    tel_raw = dict(root.telemetry)
    tel_raw.setdefault("vehicle_id", root.vehicle.id)
    tel = dataclass_from_dict(TelemetrySettings, tel_raw, "telemetry")
    noise = dataclass_from_dict(NoiseMapping, root.link.noise, "link.noise")
    local_position = dataclass_from_dict(LocalPositionMapping, root.link.local_position,
                                         "link.local_position")
    try:
        mission = mission_from_dict(root.mission, path="mission")
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return Settings(raw, root.vehicle, params, model, root.link, noise,
                    root.controller.mode, ctrl, adapt, mission, root.takeoff, sup, tel,
                    root.persistence,
                    root.log, root.loop, local_position, root.constraints)


def load_settings(path, overrides: dict | None = None) -> Settings:
    """Read a YAML file (plus optional nested overrides) into ``Settings``."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:     # e.g. a flight log given for the settings
        raise ConfigError(f"{path}: not a YAML settings file (not UTF-8 text: byte "
                          f"{exc.object[exc.start]:#04x} at offset {exc.start})") from None
    try:
        raw = load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}:{where} not valid YAML ({getattr(exc, 'problem', exc)})") \
            from None
    if raw is None:     # an empty or comment-only file: a truncated one would fly defaults
        raise ConfigError(f"{path}: the settings file is empty (no setting in it)")
    if overrides:
        raw = merge(raw or {}, overrides)
    return build_settings(raw)


class _SettingsLoader(yaml.SafeLoader):
    """YAML for settings: a key given twice in a mapping is an error (the later one would
    silently win: a second ``supervisor:`` section replaced the first), and ``1e-3`` is a
    number (YAML 1.1 reads a float without a dot as a string)."""


def _mapping_unique(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"{key!r} is given twice in one mapping", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_SettingsLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping_unique)
_SettingsLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


def load_yaml(text: str):
    """Parse settings YAML (:class:`_SettingsLoader`); raises ``yaml.YAMLError``."""
    return yaml.load(text, Loader=_SettingsLoader)


def merge(base: dict, extra: dict) -> dict:
    """Nested dict update (``extra`` wins), for command-line overrides."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
