"""Where the controller's state comes from, per autopilot flavour (pure: no sockets, no clocks).

The control cycle consumes one :class:`~repc_companion.link.codec.Odometry` per cycle. PX4
streams ODOMETRY; ArduPilot does not: it streams LOCAL_POSITION_NED (32, position and velocity,
no covariance, no attitude, no reset counter), ATTITUDE_QUATERNION (31), EKF_STATUS_REPORT (193,
flags and *normalized* variances) and, only when asked and supported, LOCAL_POSITION_NED_COV
(64). :class:`LocalPositionAssembler` builds the same ``Odometry`` from those, so the cycle is
the same for both flavours. ``link.state_source`` picks the source (``auto``: ODOMETRY for PX4,
LOCAL_POSITION_NED for ArduPilot); :class:`StateSource` is what the daemon calls.

Assembly of one LOCAL_POSITION_NED sample (the *position sample*, its time t_p):

* time: ``time_usec = time_boot_ms * 1000`` (the autopilot's boot clock). Position, velocity
  (NED) as sent; NaN fields stay NaN (the cycle treats a non-finite state as absent).
* attitude: ATTITUDE_QUATERNION if its ``time_boot_ms`` (same boot clock) is within
  ``attitude_max_age_s`` of t_p (either side), else ``q_wxyz`` and the rates are NaN (the cycle
  then uses the commanded thrust direction).
* covariance, first match wins:

  1. EKF_STATUS_REPORT fresh (received at most ``ekf_max_age_s`` before the position sample;
     the message has no timestamp) and its flags say the solution is not valid (attitude,
     horizontal and vertical velocity, a relative or absolute horizontal position and a vertical
     position all valid; not uninitialized, not in constant-position mode, no GPS glitch) ->
     **unusable** (``pose_cov``/``vel_cov`` None): the supervisor flies the conservative bound and
     publishes ``covariance_invalid``.
  2. LOCAL_POSITION_NED_COV fresh (its sample within ``cov_max_age_s`` of t_p; an epoch-stamped
     ``time_usec`` above the boot range is compared by receive time instead) and usable (known,
     PSD) -> its position and velocity blocks (SI). The p-v cross terms are dropped: ODOMETRY
     has no place for them.
  3. EKF_STATUS_REPORT fresh, flags valid, every used normalized value finite, >= 0 and <=
     ``ekf_max_normalized`` -> synthesized (see *Mapping*).
  4. otherwise unusable ("no fresh covariance source", "EKF normalized variance above ...").

* Mapping (EKF_STATUS_REPORT -> SI). ArduPilot's EKF2/EKF3 report the square root of each
  innovation test ratio: |innovation| / (gate * innovation sigma), < 0.5 good, >= 1 that
  measurement is being rejected. It is a consistency measure, not a variance, so the mapping is
  a deliberate, conservative convention (one value for all three velocity axes, one for the
  two horizontal axes, one for down)::

      sigma_vel_m_s  = max(ekf_vel_sigma_floor_m_s, velocity_variance  * ekf_vel_gate_sigma_m_s)
      sigma_ne_m     = max(ekf_pos_sigma_floor_m,   pos_horiz_variance * ekf_pos_horiz_gate_sigma_m)
      sigma_d_m      = max(ekf_pos_sigma_floor_m,   pos_vert_variance  * ekf_pos_vert_gate_sigma_m)

  i.e. a report at the gate (1.0) means the configured gate sigma; the floor is the accuracy
  the estimate never beats (set it to the VO source's noise, e.g. ArduPilot's VISO_POS_M_NSE /
  VISO_VEL_M_NSE), so a small ratio cannot make the belief overconfident. Variances are sigma^2
  on the diagonal, off-diagonals 0; the angular blocks of ``pose_cov``/``vel_cov`` are NaN
  (not reported; the cycle uses the linear blocks only). The bundled plant's ArduPilot flavour
  reports sqrt(variance) / 0.5, which the defaults (gate sigmas 0.5) invert exactly.

* Reset (ArduPilot has no reset counter in these messages): a synthetic ``reset_counter``,
  0 at start, incremented when a position sample lands more than ``reset_jump_m`` from the
  constant-velocity prediction of the previous finite sample (p_prev + v_prev dt, dt from
  ``time_boot_ms``), or when ``time_boot_ms`` goes backwards (autopilot reboot). The supervisor
  then re-anchors the reference and resets the learners, as for ODOMETRY's counter.

``quality_pct`` is -1 (no VO quality in these messages): with an unusable covariance the
measurement noise falls back to its worst-case sigmas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import codec
from ._mav import mavlink
from .covariance import CovarianceInfo

STATE_SOURCES = ("auto", "odometry", "local_position")

#: ``time_boot_ms`` is a uint32: a boot-clock ``time_usec`` is below this; larger is epoch time.
BOOT_CLOCK_MAX_US = (2**32) * 1000

MSG_ID_ATTITUDE_QUATERNION = 31
MSG_ID_LOCAL_POSITION_NED = 32
MSG_ID_LOCAL_POSITION_NED_COV = 64
MSG_ID_EKF_STATUS_REPORT = 193
MSG_ID_ODOMETRY = 331

_VALID_FLAGS = (codec.EKF_ATTITUDE | codec.EKF_VELOCITY_HORIZ | codec.EKF_VELOCITY_VERT)
_HORIZ_POS = codec.EKF_POS_HORIZ_REL | codec.EKF_POS_HORIZ_ABS
_VERT_POS = codec.EKF_POS_VERT_ABS | codec.EKF_POS_VERT_AGL
_BAD_FLAGS = codec.EKF_UNINITIALIZED | codec.EKF_CONST_POS_MODE | codec.EKF_GPS_GLITCH
_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)
for _a in (_NAN3, _NAN4):
    _a.setflags(write=False)


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) \
        and math.isfinite(value)


def _positive(name: str, value: float) -> None:
    if not (_number(value) and value > 0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class LocalPositionMapping:
    """Settings of the LOCAL_POSITION_NED assembly (config ``link.local_position``).

    Units in the names; every value finite and > 0 (``cov_rate_hz`` >= 0, 0 = not requested).
    See the module docstring for what each one does.
    """

    ekf_vel_gate_sigma_m_s: float = 0.5
    ekf_pos_horiz_gate_sigma_m: float = 0.5
    ekf_pos_vert_gate_sigma_m: float = 0.5
    ekf_vel_sigma_floor_m_s: float = 0.02
    ekf_pos_sigma_floor_m: float = 0.01
    ekf_max_normalized: float = 1.0
    ekf_max_age_s: float = 1.0
    cov_max_age_s: float = 0.1
    attitude_max_age_s: float = 0.1
    reset_jump_m: float = 0.5
    attitude_rate_hz: float = 50.0
    ekf_status_rate_hz: float = 5.0
    cov_rate_hz: float = 0.0

    def __post_init__(self):
        for f in ("ekf_vel_gate_sigma_m_s", "ekf_pos_horiz_gate_sigma_m",
                  "ekf_pos_vert_gate_sigma_m", "ekf_vel_sigma_floor_m_s",
                  "ekf_pos_sigma_floor_m", "ekf_max_normalized", "ekf_max_age_s",
                  "cov_max_age_s", "attitude_max_age_s", "reset_jump_m", "attitude_rate_hz",
                  "ekf_status_rate_hz"):
            _positive(f, getattr(self, f))
        c = self.cov_rate_hz
        if not (_number(c) and 0 <= c <= 1000):
            raise ValueError(f"cov_rate_hz: must be in [0, 1000] (0 = not requested), got {c!r}")
        for f in ("attitude_rate_hz", "ekf_status_rate_hz"):
            if getattr(self, f) > 1000:
                raise ValueError(f"{f}: must be <= 1000, got {getattr(self, f)!r}")


def resolve_state_source(kind: str, autopilot: str) -> str:
    """``odometry`` or ``local_position`` for ``link.state_source`` and the autopilot flavour.

    ``auto``: LOCAL_POSITION_NED for ArduPilot, ODOMETRY otherwise (PX4).
    """
    if kind not in STATE_SOURCES:
        raise ValueError(f"state_source must be one of {', '.join(STATE_SOURCES)}, got {kind!r}")
    if kind == "auto":
        return "local_position" if autopilot == "ardupilot" else "odometry"
    return kind


def ekf_flags_problem(flags: int) -> str:
    """Why the EKF flags do not give a valid position + velocity ("" when they do)."""
    if flags & _BAD_FLAGS:
        names = [n for n, b in (("uninitialized", codec.EKF_UNINITIALIZED),
                                ("constant-position mode", codec.EKF_CONST_POS_MODE),
                                ("GPS glitch", codec.EKF_GPS_GLITCH)) if flags & b]
        return f"EKF flags 0x{flags:04x}: {', '.join(names)}"
    missing = [n for n, ok in (("attitude/velocity", (flags & _VALID_FLAGS) == _VALID_FLAGS),
                               ("horizontal position", bool(flags & _HORIZ_POS)),
                               ("vertical position", bool(flags & _VERT_POS))) if not ok]
    return f"EKF flags 0x{flags:04x}: {', '.join(missing)} not valid" if missing else ""


def sigmas_from_ekf(ekf: codec.EkfStatusReport, m: LocalPositionMapping):
    """(sigma_pos_ned_m (3,), sigma_vel_ned_m_s (3,), problem) from the normalized variances.

    ``problem`` is "" when the values are usable; otherwise the sigmas are NaN.
    """
    vals = (ekf.velocity_variance, ekf.pos_horiz_variance, ekf.pos_vert_variance)
    if not all(math.isfinite(v) and v >= 0.0 for v in vals):
        return _NAN3, _NAN3, f"EKF normalized variance not finite/non-negative: {vals}"
    worst = max(vals)
    if worst > m.ekf_max_normalized:
        return _NAN3, _NAN3, (f"EKF normalized variance {worst:.3g} above "
                              f"ekf_max_normalized {m.ekf_max_normalized:g}")
    vel, ph, pv = vals
    s_ne = max(m.ekf_pos_sigma_floor_m, ph * m.ekf_pos_horiz_gate_sigma_m)
    s_d = max(m.ekf_pos_sigma_floor_m, pv * m.ekf_pos_vert_gate_sigma_m)
    s_v = max(m.ekf_vel_sigma_floor_m_s, vel * m.ekf_vel_gate_sigma_m_s)
    return np.array([s_ne, s_ne, s_d]), np.full(3, s_v), ""


def _cov6(var3: np.ndarray) -> np.ndarray:
    """(6, 6) read-only: ``var3`` (3,) or a (3, 3) linear block, angular block NaN diagonal."""
    c = np.zeros((6, 6))
    c[:3, :3] = np.diag(var3) if np.ndim(var3) == 1 else var3
    c[3, 3] = c[4, 4] = c[5, 5] = np.nan
    c.setflags(write=False)
    return c


@dataclass(slots=True)
class AssemblyCounters:
    """What the assembler did (monotonically increasing)."""

    samples: int = 0
    resets: int = 0
    stale_attitude: int = 0
    cov_from_lpn_cov: int = 0
    cov_from_ekf: int = 0
    cov_unusable: int = 0


@dataclass(slots=True)
class LocalPositionAssembler:
    """LOCAL_POSITION_NED (+ COV, ATTITUDE_QUATERNION, EKF_STATUS_REPORT) -> ``Odometry``.

    Stateful only for the synthetic reset counter (the previous finite position sample).
    Never raises on bad numbers. ``last_cov_source`` is ``"local_position_ned_cov"``,
    ``"ekf_status_report"`` or ``""`` (unusable) for the last sample, ``last_cov_problem`` why.
    """

    mapping: LocalPositionMapping = field(default_factory=LocalPositionMapping)
    reset_counter: int = 0
    counters: AssemblyCounters = field(default_factory=AssemblyCounters)
    last_cov_source: str = ""
    last_cov_problem: str = ""
    # (time_boot_ms, pos (3,), vel (3,)) of the last finite position sample
    _prev: tuple | None = field(default=None, init=False, repr=False)

    def _detect_reset(self, lpn: codec.LocalPositionNed) -> None:
        p = lpn.pos_ned_m
        if not np.isfinite(p).all():
            return
        prev = self._prev
        self._prev = (lpn.time_boot_ms, p, lpn.vel_ned_m_s)
        if prev is None:
            return
        t_prev, p_prev, v_prev = prev
        dt_s = (lpn.time_boot_ms - t_prev) * 1e-3
        if dt_s < 0.0:
            jumped = True                                  # time went backwards: reboot
        else:
            pred = p_prev + v_prev * dt_s if np.isfinite(v_prev).all() else p_prev
            jumped = float(np.linalg.norm(p - pred)) > self.mapping.reset_jump_m
        if jumped:
            self.reset_counter += 1
            self.counters.resets += 1

    def _covariance(self, lpn, lpn_t_rx_s, cov, cov_t_rx_s, ekf, ekf_t_rx_s):
        """(pose_cov, pose_info, vel_cov, vel_info, source, problem, estimator_type)."""
        m = self.mapping
        ekf_fresh = (ekf is not None and ekf_t_rx_s is not None
                     and lpn_t_rx_s - ekf_t_rx_s <= m.ekf_max_age_s)
        problem = ekf_flags_problem(ekf.flags) if ekf_fresh else ""
        if not problem and cov is not None and cov.cov is not None and cov.cov_info.usable:
            if cov.time_usec < BOOT_CLOCK_MAX_US:
                age_s = abs(lpn.time_usec - cov.time_usec) * 1e-6
            else:
                age_s = abs(lpn_t_rx_s - cov_t_rx_s) if cov_t_rx_s is not None else math.inf
            if age_s <= m.cov_max_age_s:
                info = CovarianceInfo(True, cov.cov_info.full, True)
                return (_cov6(cov.cov[:3, :3]), info, _cov6(cov.cov[3:6, 3:6]), info,
                        "local_position_ned_cov", "", cov.estimator_type)
        if not problem:
            if ekf_fresh:
                s_p, s_v, problem = sigmas_from_ekf(ekf, m)
                if not problem:
                    info = CovarianceInfo(True, False, True)
                    return (_cov6(s_p * s_p), info, _cov6(s_v * s_v), info,
                            "ekf_status_report", "", mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT)
            else:
                problem = "no fresh covariance source (EKF_STATUS_REPORT / LOCAL_POSITION_NED_COV)"
        info = CovarianceInfo(False, False, False, problem)
        return None, info, None, info, "", problem, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT

    def assemble(self, lpn: codec.LocalPositionNed, lpn_t_rx_s: float, *,
                 attitude: codec.AttitudeQuaternion | None = None,
                 ekf: codec.EkfStatusReport | None = None, ekf_t_rx_s: float | None = None,
                 cov: codec.LocalPositionNedCov | None = None,
                 cov_t_rx_s: float | None = None) -> codec.Odometry:
        """One ``Odometry`` for the position sample ``lpn`` (received at ``lpn_t_rx_s``,
        monotonic s) with the newest other messages (None: never received). Call once per new
        position sample (the reset detector compares consecutive samples)."""
        self.counters.samples += 1
        self._detect_reset(lpn)
        m = self.mapping
        q, rates = _NAN4, _NAN3
        if attitude is not None and \
                abs(lpn.time_boot_ms - attitude.time_boot_ms) * 1e-3 <= m.attitude_max_age_s:
            q = codec.normalize_quat(attitude.q_wxyz)
            q.setflags(write=False)
            rates = attitude.rates_frd_rad_s
        else:
            self.counters.stale_attitude += 1
        pose_cov, pose_info, vel_cov, vel_info, source, problem, est_type = self._covariance(
            lpn, lpn_t_rx_s, cov, cov_t_rx_s, ekf, ekf_t_rx_s)
        self.last_cov_source, self.last_cov_problem = source, problem
        if source == "local_position_ned_cov":
            self.counters.cov_from_lpn_cov += 1
        elif source:
            self.counters.cov_from_ekf += 1
        else:
            self.counters.cov_unusable += 1
        frame = mavlink.MAV_FRAME_LOCAL_NED
        return codec.Odometry(
            time_usec=lpn.time_usec, frame_id=frame, child_frame_id=frame,
            pos_ned_m=lpn.pos_ned_m, q_wxyz=q, vel_ned_m_s=lpn.vel_ned_m_s,
            rates_frd_rad_s=rates, pose_cov=pose_cov, pose_cov_info=pose_info,
            vel_cov=vel_cov, vel_cov_info=vel_info, reset_counter=self.reset_counter,
            quality_pct=-1, estimator_type=int(est_type),
            src_system=lpn.src_system, src_component=lpn.src_component)


@dataclass(frozen=True, slots=True)
class StateSample:
    """The newest state for the cycle: ``value`` (Odometry), the monotonic receive time of the
    source's state message (s) and how many of those arrived (same fields as the link's Slot)."""

    value: codec.Odometry
    t_rx_s: float
    count: int


class StateSource:
    """The daemon's view of the state source.

    Parameters
    ----------
    kind : str
        ``odometry`` or ``local_position`` (see :func:`resolve_state_source`).
    state_rate_hz : float
        Requested rate of the state message (``link.odometry_rate_hz``).
    mapping : LocalPositionMapping
        ``link.local_position``.

    ``marker`` is the message class whose arrival wakes a lockstep cycle; :meth:`latest` takes
    anything with the connection's ``latest(cls) -> Slot | None``.
    """

    def __init__(self, kind: str, state_rate_hz: float,
                 mapping: LocalPositionMapping | None = None):
        if kind not in ("odometry", "local_position"):
            raise ValueError(f"state source must be odometry or local_position, got {kind!r}")
        self.kind = kind
        self.state_rate_hz = float(state_rate_hz)
        self.mapping = mapping or LocalPositionMapping()
        self.assembler = LocalPositionAssembler(self.mapping)
        self.marker = codec.Odometry if kind == "odometry" else codec.LocalPositionNed
        self._last_slot = None
        self._last: StateSample | None = None

    @classmethod
    def from_settings(cls, settings) -> StateSource:
        """From the daemon's ``Settings`` (``link`` section and ``supervisor.autopilot``)."""
        link = settings.link
        kind = resolve_state_source(link.state_source, settings.supervisor.autopilot)
        return cls(kind, link.odometry_rate_hz, settings.local_position)

    def message_intervals(self) -> list[tuple[int, float]]:
        """(MAVLink message id, rate Hz) pairs to request with SET_MESSAGE_INTERVAL."""
        if self.kind == "odometry":
            return [(MSG_ID_ODOMETRY, self.state_rate_hz)]
        m = self.mapping
        out = [(MSG_ID_LOCAL_POSITION_NED, self.state_rate_hz),
               (MSG_ID_ATTITUDE_QUATERNION, m.attitude_rate_hz),
               (MSG_ID_EKF_STATUS_REPORT, m.ekf_status_rate_hz)]
        if m.cov_rate_hz > 0:
            out.append((MSG_ID_LOCAL_POSITION_NED_COV, m.cov_rate_hz))
        return out

    @property
    def eager_classes(self) -> tuple[type, ...]:
        """The codec classes a cycle reads (``MavlinkConnection.set_eager``): the others of a
        datagram are built after the cycle."""
        if self.kind == "odometry":
            return (codec.Odometry,)
        return (codec.LocalPositionNed, codec.AttitudeQuaternion, codec.EkfStatusReport,
                codec.LocalPositionNedCov)

    @property
    def cov_source(self) -> str:
        """Where the last sample's covariance came from (telemetry ``cov_source``)."""
        return "odometry" if self.kind == "odometry" else self.assembler.last_cov_source

    def latest(self, conn) -> StateSample | None:
        """The newest state (None before the first state message). Assembles a new
        LOCAL_POSITION_NED sample once; later calls for the same sample return the same."""
        if self.kind == "odometry":
            return conn.latest(codec.Odometry)
        slot = conn.latest(codec.LocalPositionNed)
        if slot is None:
            return None
        if slot is self._last_slot:
            return self._last
        att = conn.latest(codec.AttitudeQuaternion)
        ekf = conn.latest(codec.EkfStatusReport)
        cov = conn.latest(codec.LocalPositionNedCov)
        odom = self.assembler.assemble(
            slot.value, slot.t_rx_s,
            attitude=att.value if att is not None else None,
            ekf=ekf.value if ekf is not None else None,
            ekf_t_rx_s=ekf.t_rx_s if ekf is not None else None,
            cov=cov.value if cov is not None else None,
            cov_t_rx_s=cov.t_rx_s if cov is not None else None)
        self._last_slot = slot
        self._last = StateSample(odom, slot.t_rx_s, slot.count)
        return self._last
