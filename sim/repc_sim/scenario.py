"""Scenario files (YAML): vehicle, environment, sensors, autopilot settings, telemetry rates,
the reference trajectory and the constraints to report against. Schema: docs/sim.md.

``load_scenario(name_or_path)`` accepts a bundled scenario name (``hover``, ``linear_noise``,
...) or a path to a YAML file and returns a frozen, validated :class:`Scenario`. Bad input raises
:class:`repc_sim.errors.SimUserError` with one message naming the field and the value.
"""

from __future__ import annotations

import pathlib
from importlib import resources
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from repc_sim.errors import SimUserError, bad_value
from repc_sim.vehicle import PRESETS, VehicleParams

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
SCENARIO_DIR = "scenarios"


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Turbulence(_Frozen):
    sigma_m_s: float = Field(default=0.0, ge=0)
    length_scale_m: float = Field(default=5.0, gt=0)
    reference_speed_m_s: float = Field(default=2.0, gt=0)


class FanSpec(_Frozen):
    pos_ned_m: Vec3
    axis_ned: Vec3
    exit_speed_m_s: float = Field(default=6.0, ge=0)
    radius_m: float = Field(default=0.4, gt=0)
    decay_length_m: float = Field(default=1.0, gt=0)
    spread: float = Field(default=0.08, ge=0)

    @model_validator(mode="after")
    def _axis_nonzero(self):
        if sum(a * a for a in self.axis_ned) < 1e-12:
            raise ValueError("axis_ned must be a non-zero vector")
        return self


class FanRing(_Frozen):
    count: int = Field(default=8, ge=1, le=64)
    radius_m: float = Field(default=3.0, gt=0)
    center_ned_m: Vec3 = [0.0, 0.0, -1.0]
    aim_offset_deg: float = 10.0
    exit_speed_m_s: float = Field(default=6.0, ge=0)
    fan_radius_m: float = Field(default=0.4, gt=0)
    decay_length_m: float = Field(default=1.0, gt=0)
    spread: float = Field(default=0.08, ge=0)


class Wind(_Frozen):
    constant_ned_m_s: Vec3 = [0.0, 0.0, 0.0]
    turbulence: Turbulence = Turbulence()
    fans: list[FanSpec] = []
    fan_ring: FanRing | None = None


class Environment(_Frozen):
    wind: Wind = Wind()


class NoiseRegionSpec(_Frozen):
    coord: Literal["x", "y", "z", "altitude"]
    min_m: float = float("-inf")
    max_m: float = float("inf")
    sigma_m: float = Field(gt=0)

    @model_validator(mode="after")
    def _ordered(self):
        if not self.min_m < self.max_m:
            raise ValueError(f"min_m ({self.min_m}) must be below max_m ({self.max_m})")
        return self


class ImuSpec(_Frozen):
    accel_noise_m_s2: float = Field(default=0.05, gt=0)
    bias_init_sigma_m_s2: float = Field(default=0.02, ge=0)
    bias_walk_m_s2: float = Field(default=1e-4, ge=0)


class MocapSpec(_Frozen):
    sigma_m: float = Field(default=0.002, gt=0)


class VoSpec(_Frozen):
    pos_sigma_m: float = Field(default=0.01, gt=0)
    pos_per_altitude: float = Field(default=0.01, ge=0)
    vel_sigma_m_s: float = Field(default=0.02, gt=0)
    vel_per_speed: float = Field(default=0.04, ge=0)
    vel_per_altitude_1_s: float = Field(default=0.02, ge=0)
    sigma_vel_at_zero_quality_m_s: float = Field(default=0.5, gt=0)


class Sensors(_Frozen):
    imu: ImuSpec = ImuSpec()
    source: Literal["mocap", "vo"] = "mocap"
    source_rate_hz: float = Field(default=100.0, gt=0, le=100.0)
    mocap: MocapSpec = MocapSpec()
    vo: VoSpec = VoSpec()
    noise_regions: list[NoiseRegionSpec] = []


class Autopilot(_Frozen):
    flavour: Literal["px4", "ardupilot"] = "px4"
    offboard_loss_timeout_s: float = Field(default=1.0, gt=0)  # PX4 COM_OF_LOSS_T
    offboard_loss_action: Literal["hold", "land"] = "hold"  # PX4 COM_OBL_RC_ACT
    offboard_min_stream_s: float = Field(default=1.0, ge=0)
    disarm_preflight_s: float = Field(default=10.0, ge=0)  # PX4 COM_DISARM_PRFLT (0 = off)
    disarm_land_s: float = Field(default=2.0, ge=0)  # PX4 COM_DISARM_LAND: landed in any mode
    takeoff_alt_m: float = Field(default=2.5, gt=0)
    land_speed_m_s: float = Field(default=0.7, gt=0)
    guid_options: int = Field(default=0, ge=0)  # ArduPilot GUID_OPTIONS (bit 3 = thrust)
    guid_timeout_s: float = Field(default=3.0, gt=0)  # ArduPilot GUID_TIMEOUT
    pilot_speed_up_m_s: float = Field(default=2.5, gt=0)  # ArduPilot PILOT_SPEED_UP
    pilot_speed_dn_m_s: float = Field(default=1.5, gt=0)  # ArduPilot PILOT_SPEED_DN
    hover_throttle: float | None = Field(default=None, gt=0, lt=1)  # MPC_THR_HOVER, None = true


class Telemetry(_Frozen):
    odometry_rate_hz: float = Field(default=100.0, ge=0, le=100.0)
    odometry_cov_diagonal_only: bool = False
    attitude_quaternion_rate_hz: float = Field(default=50.0, ge=0, le=100.0)
    local_position_ned_rate_hz: float = Field(default=50.0, ge=0, le=100.0)
    local_position_ned_cov_rate_hz: float = Field(default=10.0, ge=0, le=100.0)
    ekf_status_report_rate_hz: float = Field(default=5.0, ge=0, le=100.0)
    # The rate of the position source's own reports (component 197, one per new measurement,
    # whatever the message; 0 = off, and then no source HEARTBEAT either).
    vo_odometry_rate_hz: float = Field(default=100.0, ge=0, le=100.0)
    # Which message the source reports with: its ODOMETRY, or VISION_POSITION_ESTIMATE (+
    # VISION_SPEED_ESTIMATE when it measures velocity) as ArduPilot VIO bridges send; auto:
    # the flavour's usual setup (px4 odometry, ardupilot vision).
    vo_message: Literal["auto", "odometry", "vision"] = "auto"


class WaypointLaps(_Frozen):
    type: Literal["waypoint_laps"]
    start_ned_m: Vec3
    end_ned_m: Vec3
    peak_speed_m_s: float = Field(gt=0)
    laps: int = Field(ge=1)
    dwell_s: float = Field(default=0.0, ge=0)


class Circle(_Frozen):
    type: Literal["circle"]
    center_ned_m: Vec3
    radius_m: float = Field(gt=0)
    plane: Literal["xy", "xz", "yz"]
    speed_m_s: float = Field(gt=0)
    laps: int = Field(ge=1)


class HoldPoint(_Frozen):
    type: Literal["hold"]
    pos_ned_m: Vec3
    duration_s: float = Field(default=10.0, gt=0)


Reference = Annotated[WaypointLaps | Circle | HoldPoint, Field(discriminator="type")]


class Mission(_Frozen):
    takeoff_alt_m: float = Field(default=1.0, gt=0)
    reference: Reference


class Constraints(_Frozen):
    vel_max_m_s: Vec3
    alpha: float = Field(default=0.001, gt=0, lt=1)
    tilt_max_deg: float = Field(default=35.0, gt=0, lt=90)

    @model_validator(mode="after")
    def _positive(self):
        if min(self.vel_max_m_s) <= 0:
            raise ValueError("every vel_max_m_s entry must be > 0")
        return self


class Initial(_Frozen):
    pos_ned_m: Vec3 = [0.0, 0.0, 0.0]
    yaw_rad: float = 0.0


class Scenario(_Frozen):
    """A validated scenario. ``vehicle`` is resolved from its preset plus overrides."""

    name: str
    description: str = ""
    duration_s: float = Field(default=60.0, gt=0)
    vehicle: VehicleParams
    initial: Initial = Initial()
    environment: Environment = Environment()
    sensors: Sensors = Sensors()
    autopilot: Autopilot = Autopilot()
    telemetry: Telemetry = Telemetry()
    mission: Mission | None = None
    constraints: Constraints | None = None

    @property
    def reference(self):
        """The mission's reference trajectory (or None)."""
        return None if self.mission is None else self.mission.reference


def bundled_names() -> list[str]:
    """Names of the scenarios shipped in repc_sim/scenarios."""
    root = resources.files("repc_sim") / SCENARIO_DIR
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def _resolve_vehicle(raw: dict) -> dict:
    veh = raw.get("vehicle")
    if isinstance(veh, str):
        veh = {"preset": veh}
    if not isinstance(veh, dict):
        raise bad_value("vehicle", veh, "expected a preset name or a mapping with 'preset'")
    veh = dict(veh)
    preset = veh.pop("preset", None)
    if preset is not None:
        if preset not in PRESETS:
            raise bad_value(
                "vehicle.preset", preset, f"unknown preset; choose one of {sorted(PRESETS)}"
            )
        base = dict(PRESETS[preset])
        if "attitude" in veh and "attitude" in base:
            veh["attitude"] = {**base["attitude"], **veh["attitude"]}
        veh = {**base, **veh}
    return {**raw, "vehicle": veh}


def _first_error(err: ValidationError) -> SimUserError:
    e = err.errors()[0]
    field = ".".join(str(p) for p in e["loc"]) or "<scenario>"
    value = e.get("input")
    msg = e["msg"]
    return bad_value(field, value if not isinstance(value, dict) else "{...}", msg)


def parse_scenario(raw: object, origin: str = "<scenario>") -> Scenario:
    """Validate a parsed YAML document (a mapping) into a :class:`Scenario`."""
    if not isinstance(raw, dict):
        raise SimUserError(
            f"{origin}: the scenario must be a YAML mapping, got {type(raw).__name__}"
        )
    try:
        return Scenario.model_validate(_resolve_vehicle(raw))
    except ValidationError as err:
        raise _first_error(err) from None


def load_scenario(name_or_path: str | pathlib.Path) -> Scenario:
    """Load a bundled scenario by name or a YAML file by path (see module docstring)."""
    text: str
    origin = str(name_or_path)
    path = pathlib.Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        try:
            text = path.read_text()
        except OSError as err:
            raise bad_value("scenario", origin, f"cannot read file ({err.strerror})") from None
    else:
        names = bundled_names()
        if origin not in names:
            raise bad_value(
                "scenario", origin, f"no such file or bundled scenario; bundled: {names}"
            )
        text = (resources.files("repc_sim") / SCENARIO_DIR / f"{origin}.yaml").read_text()
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise bad_value("scenario", origin, f"invalid YAML{where}") from None
    return parse_scenario(raw, origin)
