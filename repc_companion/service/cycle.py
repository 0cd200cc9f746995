"""One control cycle of the daemon, without I/O (DESIGN.md sections 2-4).

``ControlCycle.run(now_s, inputs)`` takes what the link layer last received (newest ODOMETRY,
HEARTBEAT, command acknowledgements) and returns what to send (attitude + thrust setpoint or
nothing, an autopilot command) and what to publish. The asyncio app (``service.app``) owns the
sockets, the clock and the worker; this class owns the flight logic: supervisor, reference,
adaptation, Robust EPC, thrust mapping. It never raises on bad numbers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from repc_companion.adaptation.factory import make_adaptation
from repc_companion.adaptation.process_noise import ModelErrorMonitor, hover_a
from repc_companion.config import Settings
from repc_companion.control.robust_epc import Estimate, RobustEPC, Status
from repc_companion.link.codec import Heartbeat, Odometry
from repc_companion.link.measurement_noise import (
    measurement_noise_from_odometry,
    measurement_noise_from_source,
)
from repc_companion.link.position_source import VisionReport
from repc_companion.mission import with_takeoff
from repc_companion.service import estimate_native as _estimate_native
from repc_companion.service.supervisor import (
    Command,
    ControllerStatus,
    Event,
    Setpoint,
    Severity,
    State,
    Supervisor,
    SupervisorInputs,
)
from repc_companion.vehicle import attitude_thrust_setpoint, euler_zyx_to_quat
from repc_companion.vehicle.constants import GRAVITY_M_S2

_BAD = {Status.BAD_ESTIMATE, Status.SOLVER_FAILED}
# The learners learn only while the vehicle flies our setpoints for sure. In LANDING the
# controller holds the mission's end point until the autopilot's LAND takes over, and the
# heartbeat that shows it (1 Hz) can come a second later: learning then would read the
# autopilot's descent as a disturbance (a 2 g compensation had built up in the fan field).
_TRACKING_STATES = frozenset({State.TAKEOFF, State.MISSION})
_LEARNING_STATES = _TRACKING_STATES        # the learners learn while the mission is flown


@dataclass(slots=True)
class CycleInputs:
    """What the link layer has, for one cycle. Ages in s (None: never received)."""

    odometry: Odometry | None = None
    odometry_age_s: float | None = None
    heartbeat: Heartbeat | None = None
    heartbeat_age_s: float | None = None
    # The position source's own fresh report (VIO / mocap component): its ODOMETRY or its
    # VISION_POSITION_ESTIMATE (+ SPEED) as a link.position_source.VisionReport; or None.
    vo: Odometry | VisionReport | None = None
    acked: frozenset = frozenset()
    rejected: frozenset = frozenset()


@dataclass(slots=True)
class CycleOutput:
    setpoint: tuple[np.ndarray, float] | None      # (q_wxyz (4,), thrust_norm) or None
    command: Command | None
    events: list = field(default_factory=list)     # supervisor Events
    state: dict | None = None                       # telemetry payload fields
    control: dict | None = None
    tube: dict | None = None
    result: object = None                           # ControlResult or None
    lap: int = -1                                   # mission lap (-1: takeoff / none)
    extra: dict | None = None                       # control-payload extension (the app's)
    model_error_ratio: list | None = None           # (3,) N-step model error / W's (warm)


#: The thrust acceleration of the level hover setpoint (read-only).
_HOVER_U = np.array([0.0, 0.0, -GRAVITY_M_S2])
_HOVER_U.flags.writeable = False


def takeoff_refusal(start_z_m: float, vehicle_z_m: float) -> str:
    """Why a takeoff from NED height ``vehicle_z_m`` (the estimate) to the mission's start at
    ``start_z_m`` cannot be flown ("" when it can): the climb needs the start above the vehicle
    (NED z smaller), as ``with_takeoff`` requires. An estimator origin below the vehicle, or a
    mission start at ground level, would otherwise end the loop when TAKEOFF is entered."""
    if start_z_m < vehicle_z_m:
        return ""
    return (f"the mission starts at z = {_z_text(start_z_m)} m (NED, up is negative), not "
            f"above the vehicle's estimate z = {_z_text(vehicle_z_m)} m: check the mission "
            "against the estimator's origin")


def _z_text(z_m: float) -> str:
    return f"{round(z_m, 2) + 0.0:.2f}"       # (round + 0.0: no "-0.00")


class ControlCycle:
    """Flight logic for one vehicle. ``settings`` from ``config.load_settings``."""

    def __init__(self, settings: Settings, ctrl: RobustEPC | None = None):
        self.s = settings
        self.ctrl = ctrl or RobustEPC(settings.model, settings.controller)
        self.dt_s = settings.controller.dt_s
        self.adapt = make_adaptation(settings.adaptation, settings.model, self.dt_s)
        # W checked in flight: the corrected model's error N steps ahead against the tube's
        self.model_error = ModelErrorMonitor(hover_a(settings.model, self.dt_s),
                                             settings.controller.process_noise,
                                             settings.controller.horizon, self.dt_s)
        self.sup = Supervisor(settings.supervisor)
        self.base_mission = settings.mission
        self.mission = None           # the flown mission (takeoff from where we are + mission)
        self.takeoff_s = 0.0
        self.offset_ned_m = np.zeros(3)
        self.params = settings.vehicle_params
        self.curve = settings.vehicle_params.thrust_curve
        self.yaw = settings.yaw_rad
        self._q_level = euler_zyx_to_quat(self.yaw, 0.0, 0.0)   # level attitude at the yaw
        self._x_prev = None
        self._u_prev = None
        self._pos_prev = None
        self._ground_z = None
        self._started = False
        self._seen_disarmed = False   # loop.start on_arm: a heartbeat said disarmed
        self._armed_reported = False
        self._a_filt = np.array([0.0, 0.0, -GRAVITY_M_S2])
        self.last_result = None
        self.cycles = 0
        self.state = State.IDLE
        self.counts = {"controller": 0, "hover": 0, "neutral": 0, "none": 0}
        n = self.ctrl.model.n
        # (n, n) zeros with the lag states' variance A_SIGMA_M_S2**2 on their diagonal
        self._cov_template = np.zeros((n, n))
        if n > 6:
            self._cov_template[6:, 6:] = np.eye(n - 6) * self.A_SIGMA_M_S2 ** 2
        # (lo (3,), hi (3,)) of the velocity constraints (+-inf where there are none)
        sc = self.ctrl.s.state_constraints
        box = sc.box_bounds() if sc.is_box() else None
        self._vel_box = ((box[0][3:6], box[1][3:6]) if box is not None
                         else (np.full(3, -np.inf), np.full(3, np.inf)))

    # -------------------------------------------------------------- helpers
    def _estimate(self, odom: Odometry):
        """Controller state [p, v] (6,) or [p, v, a] (9,) with the lag model, its covariance
        (n, n), the measurement noise V (6, 6), whether the covariance is usable and whether
        the state is finite. One compiled call for the decoders' Odometry
        (``estimate_native``); :meth:`_estimate_py`, the reference, for anything else."""
        fast = _estimate_native.fast
        if fast is not None:
            r = fast(odom, self._a_filt, self._cov_template, self.ctrl.model.n, self.s.noise,
                     False)
            if r is not None:
                return r
        return self._estimate_py(odom)

    def _estimate_py(self, odom: Odometry):
        """:meth:`_estimate` in Python (the reference of ``service._estimate``). Few numpy
        calls: this runs between the sample and the setpoint."""
        n = self.ctrl.model.n
        xs = odom.pos_ned_m.tolist() + odom.vel_ned_m_s.tolist()
        if n > 6:
            xs += self._thrust_acc(odom)[: n - 6]
        x = np.array(xs)
        finite = all(map(math.isfinite, xs))
        ok = odom.pose_cov is not None and odom.vel_cov is not None
        if ok:
            cov = self._cov_template.copy()
            cov[:3, :3] = odom.pose_cov[:3, :3]
            cov[3:6, 3:6] = odom.vel_cov[:3, :3]
            ok = odom.pose_cov_info.usable and odom.vel_cov_info.usable
        else:
            cov = np.full((n, n), np.nan)
        noise = measurement_noise_from_odometry(odom, self.s.noise)
        return x, cov, noise.V, ok, finite

    A_SIGMA_M_S2 = 0.3   # uncertainty of the thrust-acceleration estimate (lag model)

    def warm_up_state(self):
        """(x (n,), cov (n, n)) for ``RobustEPC.warm_up``: hovering at the origin (the lag
        states at hover thrust) with the estimator's best-case covariance."""
        n = self.ctrl.model.n
        x = np.zeros(n)
        if n > 6:
            x[8] = -GRAVITY_M_S2
        m = self.s.noise
        cov = self._cov_template.copy()
        cov[:6, :6] = np.diag([m.sigma_pos_best_m ** 2] * 3 + [m.sigma_vel_best_m_s ** 2] * 3)
        return x, cov

    def _thrust_acc(self, odom: Odometry) -> list[float]:
        """Thrust acceleration the vehicle produces now (3 floats): the magnitude of the
        lag-filtered command along the measured body -z axis (the commanded vector if no
        attitude)."""
        a = self._a_filt
        q = odom.q_wxyz
        if q is None:
            return a.tolist()
        w, x, y, z = q.tolist()
        if not all(math.isfinite(v) for v in (w, x, y, z)):
            return a.tolist()
        a0, a1, a2 = a.tolist()
        mag = -math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        return [mag * 2 * (x * z + w * y), mag * 2 * (y * z - w * x),
                mag * (1 - 2 * (x * x + y * y))]

    def _filter_command(self, u: np.ndarray) -> None:
        """The command just given, for the lag filter of the thrust acceleration: applied by
        ``after_send`` (or at the next cycle's start), off the latency path."""
        self._u_filter = u

    def _apply_filter(self) -> None:
        u, self._u_filter = self._u_filter, None
        lag = getattr(self.ctrl.model, "lag_s", None)
        if u is None or lag is None:
            return
        k = 1.0 - math.exp(-self.dt_s / lag)
        self._a_filt = self._a_filt + k * (u - self._a_filt)

    _u_filter = None

    def _setpoint_level(self, thrust_norm: float):
        return self._q_level, float(thrust_norm)

    def hover_setpoint(self):
        """Level attitude at hover thrust (the airborne fallback)."""
        return self._setpoint_level(self.curve.hover_throttle)

    def neutral_setpoint(self):
        """Level attitude, idle thrust (on the ground; before/while arming; at shutdown)."""
        return self._setpoint_level(0.0)

    def _reference(self, mission_t_s, x, u_comp_m_s2=None):
        """(reference (N, n), input reference (N, m) or None) for the controller.

        The reference is the mission's [p, v] (the held position if none). The input
        reference feeds the path's acceleration forward (``model.reference_thrust``: thrust
        acceleration incl. drag and gravity per stage), so that flying a curve is not
        penalized as control effort; without it the plan under-turns and a 1.5 m circle at
        2 m/s is flown 0.1-0.3 m wide (beyond the paper's cost, DESIGN.md 2.7). For the lag
        model's thrust-acceleration states the reference is the same feed-forward plus the
        learned compensation u_c (shape (3,)): their stage weight is zero, but the DARE
        terminal weight is not, and a hover-only reference there fights the compensated
        equilibrium (a steady offset of 13 % of the unadapted one in a 6 m/s crosswind)."""
        rows = None
        if self.mission is not None and mission_t_s is not None:
            rows = self._mission_horizon(mission_t_s)
        return self._reference_from(rows, x, u_comp_m_s2)

    def _reference_from(self, rows, x, u_comp_m_s2):
        """``_reference`` for mission states r_0 .. r_N (N + 1, 6) (None: hold x's position)."""
        N, n = self.ctrl.s.horizon, self.ctrl.model.n
        ref = np.zeros((N, n))
        u_ff = None
        if rows is None:
            ref[:, :3] = x[:3]
        else:
            ref[:, :6] = rows[1:]
            ref[:, :3] += self.offset_ned_m
            thrust = getattr(self.ctrl.model, "reference_thrust", None)
            if thrust is not None:
                # Only the part of the reference the vehicle may fly is fed forward: past a
                # velocity limit it stays at the limit (a reference above it, e.g. linear_noise's
                # 2.7 m/s peak on a 2 m/s limit, would otherwise ask for its deceleration while
                # the vehicle is still catching up at the limit).
                lo, hi = self._vel_box
                u_ff = thrust(np.clip(rows[:, 3:6], lo, hi), self.dt_s)
        if n > 6:
            # x_{k+1}'s thrust acceleration acts during step k + 1
            ref[:, 6:9] = (np.array([0.0, 0.0, -GRAVITY_M_S2]) if u_ff is None else
                           np.vstack([u_ff[1:], u_ff[-1:]]))
            if u_comp_m_s2 is not None and np.isfinite(u_comp_m_s2).all():
                ref[:, 6:9] += u_comp_m_s2
        return ref, u_ff

    # A cycle triggered by a sample evaluates the mission at the sample's time, one period
    # after the previous one: ``after_send`` computes that horizon after the setpoint is
    # out, and the next cycle takes it when its mission time matches (to 1 us).
    _HORIZON_MATCH_S = 1e-6

    def _mission_horizon(self, mission_t_s: float) -> np.ndarray:
        """The mission's states r_0 .. r_N at ``mission_t_s`` + k dt (N + 1, 6), precomputed
        when it was foreseen."""
        pre = self._next_horizon
        self._last_mission_t = mission_t_s
        if pre is not None and pre[0] is self.mission and \
                abs(pre[1] - mission_t_s) < self._HORIZON_MATCH_S:
            return pre[2]
        return self._mission_rows(mission_t_s)

    def _mission_rows(self, mission_t_s: float) -> np.ndarray:
        return self.mission.horizon(mission_t_s - self.dt_s, self.dt_s, self.ctrl.s.horizon + 1)

    def after_send(self) -> None:
        """Off the latency path, once the setpoint is out: the last cycle's telemetry payloads
        (``CycleOutput.state``, ``control``, ``tube``), the lag filter, the learner update for
        the last transition, the next cycle's mission horizon (one period ahead of this
        one's), and the controller's look-ahead at the predicted next cycle."""
        out = self._tel[0] if self._tel is not None else None
        self._fill_telemetry()
        self._apply_filter()
        look, self._look = self._look, None
        self._check_model(look, out)
        if self._to_learn is not None:
            self.adapt.observe(*self._to_learn)
            self._to_learn = None
        t = self._last_mission_t
        self._last_mission_t = None
        if t is not None and self.mission is not None:
            t_next = t + self.dt_s
            self._next_horizon = (self.mission, t_next, self._mission_rows(t_next))
        self._pre = None
        if look is None:
            self._pred_next = None
            self.ctrl.prepare_next()
            return
        # The next cycle, predicted by the model from this one: its learned correction and
        # reference are formed now, and the controller looks ahead at its QP. The learner is
        # queried at the predicted state instead of the measured one (they differ by the
        # prediction error, millimetres; the correction is low-pass filtered at a few Hz).
        x, u, cov, V, held = look
        x_pred = self.ctrl.predict(x, u, self._corr_now)
        self._pred_next = x_pred
        # (the filter is not stepped here: the next cycle commits this step if it uses it,
        # and steps it itself if not: once a cycle either way)
        corr_next, filt_next = self.adapt.look_ahead(x_pred, u)
        rows = None if held or self._next_horizon is None else self._next_horizon[2]
        ref, u_ff = self._reference_from(rows, x_pred, corr_next.u_comp)
        if rows is not None:
            self._pre = (u, self._next_horizon[1], self.offset_ned_m, corr_next, ref, u_ff,
                         filt_next)
        self.ctrl.prepare_next(Estimate(x_pred, cov, V), ref, corr_next, u_ff)

    def _check_model(self, look, out) -> None:
        """The model-error monitor: this cycle's residual against the previous cycle's
        prediction, over consecutive learning cycles (airborne, TAKEOFF/MISSION; a break
        restarts its window). The warm ratio goes into the cycle's control payload."""
        if look is None or self._to_learn is None or self._pred_next is None:
            self.model_error.reset()
            return
        r = look[0] - self._pred_next
        if float(np.abs(r).max()) > self.s.adaptation.max_abs_residual:
            self.model_error.reset()    # an outlier the learner rejects too (a reset, a jump)
            return
        self.model_error.update(r)
        ratio = self.model_error.ratio()
        if out is not None and ratio is not None:
            out.model_error_ratio = [round(v, 3) for v in ratio.tolist()]

    _pred_next = None   # the model's prediction of the next controller cycle's state (n,)
    _pre = None    # (u_prev, mission time, offset, correction, reference, input reference,
    #                 the filter state the correction assumes)
    _corr_now = None

    _look = None   # (x, u, cov, V, correction, position held) of the last controller cycle

    _next_horizon = None
    _last_mission_t = None

    _PRE_TAKEOFF = (State.IDLE, State.PREFLIGHT, State.ARMING)

    def _takeoff_refusal(self, x) -> str:
        return takeoff_refusal(float(self.base_mission.start_ned_m[2]), float(x[2]))

    def _start_mission(self, x):
        """Takeoff from the current position to the mission start, then the mission (once a
        flight: a HOLD that resumes TAKEOFF keeps it)."""
        to = self.s.takeoff
        self.mission = with_takeoff(self.base_mission, to.climb_speed_m_s,
                                    from_ned_m=tuple(float(v) for v in x[:3]),
                                    accel_m_s2=to.accel_m_s2, hover_s=to.hover_s)
        self.takeoff_s = self.mission.duration_s - self.base_mission.duration_s
        self.offset_ned_m = np.zeros(3)
        self._ground_z = float(x[2])

    def _start_gate(self, now_s: float, hb, armed: bool) -> Event | None:
        """The go (``loop.start``), latched once given. ``auto``: at once. ``on_arm``: on an
        arming the daemon saw, i.e. armed after a heartbeat that said disarmed. A vehicle that
        is already armed when the daemon first hears it (the daemon restarted in flight, a
        pilot flying it by hand) is never taken over: one warning, and the go waits until it
        is disarmed and armed again. Returns that warning's event (None otherwise)."""
        if self.s.loop.start == "auto":
            self._started = True
            return None
        if hb is None:
            return None
        if not armed:
            self._seen_disarmed = True
            return None
        if self._seen_disarmed:
            self._started = True
            return None
        if self._armed_reported:
            return None
        self._armed_reported = True
        return Event(now_s, "start_refused_armed", Severity.WARNING,
                     "the vehicle was already armed when the daemon came up (a restart in "
                     "flight, or flown by hand): not taking control; it starts on the next "
                     "arming (disarm, then arm on the ground)")

    # -------------------------------------------------------------- the cycle
    def run(self, now_s: float, inp: CycleInputs) -> CycleOutput:
        t0 = time.perf_counter_ns()
        if self._u_filter is not None:     # after_send was not called after the last cycle
            self._apply_filter()
        self.cycles += 1
        odom = inp.odometry
        x = cov = V = None
        finite = cov_ok = False
        if odom is not None:
            x, cov, V, cov_ok, finite = self._estimate(odom)
            vo = inp.vo
            src = None if vo is None else measurement_noise_from_source(vo, self.s.noise)
            if src is not None:       # the source's own report of its noise (DESIGN.md 2.3)
                V = src.V
                self.noise_source = "vo"
            else:
                self.noise_source = "autopilot"
        hb = inp.heartbeat
        if hb is not self._hb_seen:        # a new heartbeat (1 Hz): its two flags, once
            self._hb_seen = hb
            self._hb_flags = (bool(hb is not None and hb.in_offboard),
                              bool(hb is not None and hb.armed))
        in_offboard, armed = self._hb_flags
        landed = True
        if finite and self._ground_z is not None:
            _pn, _pe, pd, vn, ve, vd = x[:6].tolist()
            landed = (pd > self._ground_z - 0.15) and math.sqrt(vn * vn + ve * ve
                                                                + vd * vd) < 0.3
        elif finite:
            landed = not armed
        mission_t = None
        takeoff_done = finished = False
        if self.mission is not None and self.sup.state in (State.TAKEOFF, State.MISSION,
                                                           State.HOLD):
            mission_t = self._mission_t_hint
            takeoff_done = mission_t is not None and mission_t >= self.takeoff_s
            finished = mission_t is not None and mission_t >= self.mission.duration_s
        ctrl_status = ControllerStatus.OK
        res = self.last_result
        if res is not None:
            ctrl_status = (ControllerStatus.NOT_OK if res.status in _BAD else
                           ControllerStatus.INTERMEDIATE if not res.hit else ControllerStatus.OK)
        gate_event = None if self._started else self._start_gate(now_s, hb, armed)
        refusal = self._takeoff_refusal(x) if finite and self.mission is None else ""
        sin = SupervisorInputs(
            start_requested=self._started,
            heartbeat_age_s=inp.heartbeat_age_s, in_offboard_mode=in_offboard, armed=armed,
            landed=bool(landed), state_age_s=inp.odometry_age_s, state_finite=finite,
            covariance_valid=bool(cov_ok), reset_counter=None if odom is None else
            int(odom.reset_counter), controller_status=ctrl_status,
            takeoff_complete=takeoff_done, mission_finished=finished,
            acked=inp.acked, rejected=inp.rejected, tracking_error_m=self.tracking_error_m,
            takeoff_refusal=refusal if self.sup.state in self._PRE_TAKEOFF else "")
        dec = self.sup.update(now_s, sin)
        self.state = dec.state
        if (dec.state == State.TAKEOFF and self.mission is None and finite
                and not refusal):     # (refused before TAKEOFF: never here)
            self._start_mission(x)
        self._mission_t_hint = dec.mission_t_s
        if dec.reanchor_reference and finite and self._pos_prev is not None:
            jump = x[:3] - self._pos_prev      # the estimator's reset: its frame moved
            self.offset_ned_m = self.offset_ned_m + jump
            if self._ground_z is not None:
                self._ground_z += float(jump[2])
        if dec.reset_learners:
            self.adapt.reset()
            self._pred_next = None      # an estimator reset: the jump is not model error
        out = CycleOutput(None, dec.command, list(dec.events))
        if gate_event is not None:
            out.events.append(gate_event)
        result = ref = None
        if dec.setpoint == Setpoint.CONTROLLER and finite:
            airborne = self._ground_z is not None and x[2] < self._ground_z - 0.3
            if (self._x_prev is not None and self._u_prev is not None and airborne
                    and dec.state in _LEARNING_STATES):
                # Learned after the setpoint is out (``after_send``): not on the latency path.
                self._to_learn = (x, self._u_prev, self._x_prev)
            u_prev = self._u_prev if self._u_prev is not None else \
                np.array([0.0, 0.0, -GRAVITY_M_S2])
            pre, self._pre = self._pre, None
            mt = dec.mission_t_s
            if (pre is not None and pre[0] is u_prev and mt is not None
                    and abs(pre[1] - mt) < self._HORIZON_MATCH_S
                    and pre[2] is self.offset_ned_m and not dec.reset_learners):
                corr, ref, u_ff = pre[3], pre[4], pre[5]     # formed by after_send
                self.adapt.commit(pre[6])                     # its filter step is this one
                self._last_mission_t = mt
            else:
                corr = self.adapt.correction(x, u_prev)
                ref, u_ff = self._reference(mt, x, corr.u_comp)
            self._corr_now = corr
            result = self.ctrl.step(Estimate(x, cov, V), ref, corr, u_ff)
            self.last_result = result
            if dec.controller_degraded:
                out.setpoint = self.hover_setpoint()
                u_sent = _HOVER_U
            else:
                q, thrust, u_realized = attitude_thrust_setpoint(result.u_applied, self.yaw,
                                                                 self.params, self.curve)
                out.setpoint = (q, thrust)
                # what the vehicle is told to fly: the command after the tilt and thrust
                # limits (the lag state, the learners and the look-ahead model it)
                u_sent = result.u_applied if u_realized is None else u_realized
            self._u_prev = u_sent
            self._x_prev = x
            self._look = (x, u_sent, cov, V, self.mission is None or dec.mission_t_s is None)
            self._filter_command(u_sent)
            self.counts["controller"] += 1
        elif dec.setpoint in (Setpoint.HOVER_LEVEL, Setpoint.CONTROLLER):
            out.setpoint = self.hover_setpoint()
            self._filter_command(_HOVER_U)
            self.counts["hover"] += 1
        elif dec.setpoint == Setpoint.NEUTRAL:
            out.setpoint = self.neutral_setpoint()
            self._filter_command(np.zeros(3))
            self.counts["neutral"] += 1
        else:
            self.counts["none"] += 1
        if finite:
            self._pos_prev = x[:3]      # (a view: x is this cycle's own array, never written)
        out.result = result
        # The telemetry payloads are built by ``after_send`` (off the latency path).
        self._tel = (out, dec, ref, odom if finite else None, x, cov, V, inp.vo,
                     inp.odometry_age_s, time.perf_counter_ns() - t0)
        return out

    _mission_t_hint = None
    #: The last controller cycle's distance (m) of the estimate from the reference position
    #: in TAKEOFF / MISSION (None otherwise), for the supervisor's tracking failsafe at the
    #: next cycle (computed after the send), and its largest value in this flight.
    tracking_error_m: float | None = None
    tracking_error_max_m: float = 0.0
    #: Where this cycle's V came from: "vo" (the position source's own report) or
    #: "autopilot" (the autopilot's covariance / quality rules).
    noise_source = "autopilot"
    _to_learn = None
    _tel = None
    _hb_seen = None                 # the last heartbeat seen and its (in_offboard, armed)
    _hb_flags = (False, False)

    def _fill_telemetry(self) -> None:
        """The last cycle's ``state``, ``control`` and ``tube`` payloads (telemetry fields)."""
        if self._tel is None:
            return
        out, dec, ref, odom, x, cov, V, vo, age_s, cycle_ns = self._tel
        self._tel = None
        result = out.result
        if result is not None:
            tu = result.timings_us
            out.control = {"u_ned_m_s2": result.u_applied,
                           "controller_index": result.controller_index, "hit": result.hit,
                           "query_us": tu.get("query_us", 0.0) + tu.get("intermediate_us", 0.0),
                           "mode": dec.state.value, "status": result.status.value,
                           "setpoint_pos_ned_m": ref[0, :3], "setpoint_vel_ned_m_s": ref[0, 3:6],
                           "q_wxyz_cmd": out.setpoint[0], "thrust_norm": out.setpoint[1],
                           "cycle_us": cycle_ns / 1e3}
            mt = dec.mission_t_s
            out.lap = (-1 if mt is None or mt < self.takeoff_s
                       else int(self.base_mission.lap_index(mt - self.takeoff_s)))
            out.tube = {"delta_x": result.delta_x[:, :6], "delta_u": result.delta_u}
            if dec.state in _TRACKING_STATES and odom is not None:
                e = math.dist(x[:3].tolist(), ref[0, :3].tolist())
                self.tracking_error_m = e
                if e > self.tracking_error_max_m:
                    self.tracking_error_max_m = e
            else:
                self.tracking_error_m = None
        else:
            self.tracking_error_m = None
        if odom is not None:
            d = np.diag(cov)[:6]
            out.state = {"pos_ned_m": x[:3], "vel_ned_m_s": x[3:6],
                         "cov_diag": d if np.isfinite(d).all() else np.full(6, np.nan),
                         "vo_quality_pct": int((vo if self.noise_source == "vo" else
                                                odom).quality_pct),
                         "time_usec": int(odom.time_usec),
                         "q_wxyz": odom.q_wxyz, "age_s": age_s,
                         "reset_counter": int(odom.reset_counter),
                         "meas_noise_diag": None if V is None else V.diagonal(),
                         "meas_noise_source": self.noise_source}

    @property
    def finished(self) -> bool:
        return self.state == State.DONE
