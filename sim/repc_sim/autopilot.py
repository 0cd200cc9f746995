"""Autopilot emulator logic (no I/O): arming rules, flight modes, the offboard handshake and
setpoint-loss failsafes, ArduPilot GUIDED_NOGPS thrust semantics. Time is simulated time.

Rules (PX4 flavour):
- OFFBOARD is accepted only when SET_ATTITUDE_TARGET has streamed for more than
  ``offboard_min_stream_s`` (1 s) with no gap longer than COM_OF_LOSS_T; otherwise DENIED.
- In OFFBOARD, when no setpoint arrives for COM_OF_LOSS_T the vehicle switches to the
  configured failsafe (AUTO.LOITER = hold, or AUTO.LAND).
- Arming is DENIED while in air, in a land mode, with an unconverged estimate
  (position sigma > 0.5 m) or, in OFFBOARD, without a live setpoint stream; param2 = 21196 forces.
  Disarming in air is DENIED unless forced. Armed on the ground without taking off for
  ``disarm_preflight_s`` -> auto-disarm; landing in AUTO.LAND -> auto-disarm after 1 s, in any
  other mode after ``disarm_land_s`` (COM_DISARM_LAND, 2 s).
- A SET_ATTITUDE_TARGET that gives neither the attitude nor the roll and pitch rates (e.g.
  everything ignored: the daemon's lockstep tick) is dropped, as PX4's receiver does: it does
  not keep OFFBOARD alive (ArduPilot: one that ignores the throttle is dropped too). A lockstep
  plant still steps on it.
- Commands and setpoints are taken only when addressed to system 1, component 1 (or 0).
ArduPilot flavour: GUIDED_NOGPS (20) has no stream requirement; ``thrust`` is a climb rate
(0.5 = hold, 1 = PILOT_SPEED_UP up, 0 = PILOT_SPEED_DN down) unless GUID_OPTIONS bit 3 (8)
is set, then it is thrust; after GUID_TIMEOUT without a setpoint the vehicle levels and holds
altitude (climb rate 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from repc_sim.attitude_control import AttitudeCommand
from repc_sim.flavours import Flavour, ModeDef
from repc_sim.frames import quat_from_euler, quat_to_euler, quat_to_rot
from repc_sim.position_control import PositionController
from repc_sim.scenario import Autopilot as AutopilotCfg

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_MAGIC = 21196
# SET_ATTITUDE_TARGET type_mask bits
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE = 1, 2, 4
THRUST_BODY_SET, THROTTLE_IGNORE, ATTITUDE_IGNORE = 32, 64, 128
GUID_OPTIONS_THRUST = 8


@dataclass
class Setpoint:
    """Last SET_ATTITUDE_TARGET as the autopilot interprets it."""

    q_wxyz: np.ndarray | None = None
    rates_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrust: float = 0.0
    t_s: float = -math.inf


class Autopilot:
    """See module docstring. ``update`` is called once per control period."""

    def __init__(self, cfg: AutopilotCfg, flavour: Flavour, hover_throttle: float, params: dict):
        self.cfg = cfg
        self.flavour = flavour
        self.params = params  # live parameter table (PARAM_SET writes here), name -> float
        self.armed = False
        self.mode: ModeDef = flavour.modes[flavour.boot_mode]
        self.behaviour = self.mode.behaviour
        self.setpoint = Setpoint()
        self.stream_start_s = -math.inf
        self.events: list[tuple[float, str]] = []
        self._pos_ctl = PositionController(hover_throttle)
        self._target = np.zeros(3)
        self._armed_at_s = 0.0
        self._took_off = False
        self._landed_since_s: float | None = None
        self._yaw_hold = 0.0
        self._t = 0.0
        self._landed = True
        self._est_pos = np.zeros(3)
        self._yaw = 0.0

    # ----------------------------------------------------------------------- inputs
    def observe(self, est_pos: np.ndarray, q_wxyz: np.ndarray, landed: bool) -> None:
        """What the estimator says now: the position and yaw a mode change holds. The world
        calls it once at start-up too, so that a command before the first step (a lockstep
        plant frozen at t = 0) holds where the vehicle stands, not the origin."""
        self._est_pos = est_pos
        self._yaw = quat_to_euler(q_wxyz)[2]
        self._landed = landed

    def on_setpoint(self, t_s: float, type_mask: int, q_wxyz, rates, thrust: float) -> None:
        """Record a SET_ATTITUDE_TARGET (type_mask honoured; non-finite fields ignored).

        Attitude given: track it. ATTITUDE_IGNORE with the roll and pitch rates given: track
        the rates (an ignored yaw rate = 0). Neither: dropped, no keep-alive (PX4's receiver
        publishes its offboard setpoint only for an attitude or roll + pitch rates);
        ArduPilot also drops one with THROTTLE_IGNORE. Otherwise THROTTLE_IGNORE keeps the
        thrust.
        """
        sp = self.setpoint
        rate_bits = (IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE)
        attitude = not type_mask & ATTITUDE_IGNORE
        body_rates = not type_mask & (IGNORE_ROLL_RATE | IGNORE_PITCH_RATE)
        if not (attitude or body_rates):
            return
        if self.flavour.name == "ardupilot" and type_mask & THROTTLE_IGNORE:
            return
        if attitude:
            w, x, y, z = (float(v) for v in q_wxyz)
            n = math.sqrt(w * w + x * x + y * y + z * z)
            if not math.isfinite(n) or n < 1e-6:
                return
            sp.q_wxyz = np.array([w / n, x / n, y / n, z / n])
        else:
            r = [0.0 if not math.isfinite(v) else float(v) for v in rates]
            for i, bit in enumerate(rate_bits):
                if type_mask & bit:
                    r[i] = 0.0
            sp.q_wxyz = None
            sp.rates_frd_rad_s = np.array(r)
        if not type_mask & THROTTLE_IGNORE and math.isfinite(thrust):
            sp.thrust = min(max(float(thrust), 0.0), 1.0)
        if t_s - sp.t_s > self.loss_timeout_s:
            self.stream_start_s = t_s
        sp.t_s = t_s

    @property
    def loss_timeout_s(self) -> float:
        if self.flavour.name == "ardupilot":
            return float(self.params.get("GUID_TIMEOUT", self.cfg.guid_timeout_s))
        return float(self.params.get("COM_OF_LOSS_T", self.cfg.offboard_loss_timeout_s))

    def stream_alive(self, t_s: float) -> bool:
        """True when setpoints stream with no gap above the loss timeout for > min stream time."""
        fresh = t_s - self.setpoint.t_s <= self.loss_timeout_s
        return fresh and t_s - self.stream_start_s > self.cfg.offboard_min_stream_s

    def _event(self, text: str) -> None:
        self.events.append((self._t, text))

    def _set_mode(self, mode: ModeDef, behaviour: str | None = None, why: str = "") -> None:
        entering = behaviour or mode.behaviour
        if mode != self.mode or entering != self.behaviour:
            self._event(f"mode {self.mode.name} -> {mode.name}{' (' + why + ')' if why else ''}")
        self.mode = mode
        self.behaviour = entering
        self._pos_ctl.reset()
        self._target = self._est_pos.copy()
        self._yaw_hold = self._yaw
        if entering == "takeoff":
            # Climb to the takeoff altitude above home (the ground at z = 0).
            self._target[2] = -float(self.params.get("MIS_TAKEOFF_ALT", self.cfg.takeoff_alt_m))

    # ----------------------------------------------------------------------- commands
    def request_mode(self, t_s: float, custom_mode: int, sub_mode: int | None) -> int:
        """DO_SET_MODE / SET_MODE. Returns a MAV_RESULT."""
        self._t = t_s
        mode = self.flavour.mode_from_request(custom_mode, sub_mode)
        if mode is None:
            return DENIED
        if mode.behaviour == "offboard" and not self.stream_alive(t_s):
            self._event("OFFBOARD refused: no setpoint stream for > 1 s")
            return DENIED
        if mode.behaviour == "takeoff" and not self.armed:
            return DENIED
        self._set_mode(mode)
        return ACCEPTED

    def arm(self, t_s: float, arm: bool, force: bool, pos_sigma_m: float) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM. Returns a MAV_RESULT."""
        self._t = t_s
        if arm:
            if self.armed:
                return ACCEPTED
            if not force:
                if not self._landed:
                    return DENIED
                if self.behaviour == "land" or pos_sigma_m > 0.5:
                    return DENIED
                if self.behaviour == "offboard" and not self.stream_alive(t_s):
                    return DENIED
            self.armed = True
            self._armed_at_s = t_s
            self._took_off = False
            self._pos_ctl.reset()
            self._event("armed")
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not self._landed and not force:
            return DENIED
        self._disarm("disarmed by command")
        return ACCEPTED

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._event(why)

    def takeoff(self, t_s: float) -> int:
        """MAV_CMD_NAV_TAKEOFF."""
        self._t = t_s
        if not self.armed:
            return DENIED
        mode = self.flavour.modes[self.flavour.takeoff_mode]
        self._set_mode(mode, "takeoff")
        return ACCEPTED

    def land(self, t_s: float) -> int:
        """MAV_CMD_NAV_LAND."""
        self._t = t_s
        self._set_mode(self.flavour.modes[self.flavour.land_mode])
        return ACCEPTED

    # ----------------------------------------------------------------------- control
    def update(
        self,
        t_s: float,
        dt_s: float,
        est_pos: np.ndarray,
        est_vel: np.ndarray,
        q_wxyz: np.ndarray,
        landed: bool,
    ) -> AttitudeCommand:
        """Mode logic and the setpoint the attitude controller tracks this period."""
        self._t = t_s
        self.observe(est_pos, q_wxyz, landed)
        if not landed:
            self._took_off = True
        self._failsafes(t_s, landed)
        if not self.armed:
            return AttitudeCommand(None, np.zeros(3), 0.0, motors_off=True)
        b = self.behaviour
        if b in ("offboard", "guided_nogps"):
            return self._external(t_s, dt_s, est_vel, q_wxyz)
        if b == "stabilize":
            return AttitudeCommand(quat_from_euler(0.0, 0.0, self._yaw_hold), np.zeros(3), 0.0)
        if landed and b in ("hold", "land"):
            return AttitudeCommand(quat_from_euler(0.0, 0.0, self._yaw_hold), np.zeros(3), 0.0)
        vz_ff = (
            float(self.params.get("MPC_LAND_SPEED", self.cfg.land_speed_m_s))
            if b == "land"
            else 0.0
        )
        q, thr = self._pos_ctl.position(
            self._target, vz_ff, est_pos, est_vel, self._yaw_hold, dt_s, hold_z=b != "land"
        )
        if b == "takeoff" and abs(est_pos[2] - self._target[2]) < 0.15:
            self._set_mode(self.flavour.modes[self.flavour.hold_mode], why="takeoff done")
        return AttitudeCommand(q, np.zeros(3), thr)

    def _external(
        self, t_s: float, dt_s: float, est_vel: np.ndarray, q_wxyz: np.ndarray
    ) -> AttitudeCommand:
        sp = self.setpoint
        if self.behaviour == "guided_nogps":
            if t_s - sp.t_s > self.loss_timeout_s:
                # GUID_TIMEOUT: level, hold altitude.
                thr = self._pos_ctl.climb_rate_thrust(0.0, est_vel, 1.0, dt_s)
                return AttitudeCommand(quat_from_euler(0.0, 0.0, self._yaw), np.zeros(3), thr)
            if int(self.params.get("GUID_OPTIONS", self.cfg.guid_options)) & GUID_OPTIONS_THRUST:
                return AttitudeCommand(sp.q_wxyz, sp.rates_frd_rad_s, sp.thrust)
            up = float(self.params.get("PILOT_SPEED_UP", self.cfg.pilot_speed_up_m_s))
            dn = float(self.params.get("PILOT_SPEED_DN", self.cfg.pilot_speed_dn_m_s))
            climb = (sp.thrust - 0.5) * 2.0 * (up if sp.thrust >= 0.5 else dn)
            if self._landed and climb <= 0.0:
                # ArduPilot stays landed (spooled down) until a positive climb rate is asked.
                self._pos_ctl.reset()
                return AttitudeCommand(sp.q_wxyz, sp.rates_frd_rad_s, 0.0)
            tilt_cos = float(quat_to_rot(q_wxyz)[2, 2])
            thr = self._pos_ctl.climb_rate_thrust(climb, est_vel, tilt_cos, dt_s)
            return AttitudeCommand(sp.q_wxyz, sp.rates_frd_rad_s, thr)
        return AttitudeCommand(sp.q_wxyz, sp.rates_frd_rad_s, sp.thrust)

    def _failsafes(self, t_s: float, landed: bool) -> None:
        if self.behaviour == "offboard" and t_s - self.setpoint.t_s > self.loss_timeout_s:
            act = self.params.get("COM_OBL_RC_ACT")
            land = (int(act) == 4) if act is not None else self.cfg.offboard_loss_action == "land"
            name = self.flavour.land_mode if land else self.flavour.hold_mode
            self._set_mode(self.flavour.modes[name], why="failsafe: offboard setpoint lost")
        if not self.armed:
            self._landed_since_s = None
            return
        self._landed_since_s = (
            (self._landed_since_s if self._landed_since_s is not None else t_s) if landed else None
        )
        landed_for = t_s - (self._landed_since_s or t_s)
        if self.behaviour == "land" and landed and self._took_off and landed_for >= 1.0:
            self._disarm("auto-disarm: landed")
        elif (
            self.cfg.disarm_land_s > 0
            and landed
            and self._took_off
            and landed_for >= self.cfg.disarm_land_s
        ):
            self._disarm(f"auto-disarm: landed in {self.mode.name} (COM_DISARM_LAND)")
        elif (
            self.cfg.disarm_preflight_s > 0
            and landed
            and not self._took_off
            and t_s - self._armed_at_s >= self.cfg.disarm_preflight_s
        ):
            self._disarm("auto-disarm: no takeoff after arming")
