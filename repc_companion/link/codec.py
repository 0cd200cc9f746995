"""MAVLink messages <-> repc dataclasses (pure: no sockets, no clocks).

Decoding: :func:`decode` turns a pymavlink message of a type the daemon consumes into a frozen
dataclass and returns None for every other type. A message of a consumed type that cannot be
represented (unsupported frame) raises :class:`DecodeError`.

Encoding: ``encode_*`` build the pymavlink message objects the daemon sends; packing, sequence
numbers, the source ids (component 191) and signing belong to the connection's MAVLink object.

Conventions: quaternions (w, x, y, z), body frame FRD, local frame NED, SI units in names.
Covariance handling is in :mod:`repc_companion.link.covariance`.

The hot messages (ODOMETRY, ATTITUDE_QUATERNION, LOCAL_POSITION_NED(_COV), EKF_STATUS_REPORT,
HEARTBEAT, VISION_POSITION_ESTIMATE, VISION_SPEED_ESTIMATE) are built by ``*_from_fields``
functions from the field values, which both :func:`decode` (pymavlink messages) and
:mod:`repc_companion.link.frames` (raw frames) call.
Their vector and matrix fields are read-only float64 views into one array per message.
"""

from __future__ import annotations

import math
import operator
import struct
from dataclasses import dataclass

import numpy as np

from ._mav import mavlink
from .covariance import (
    CovarianceInfo,
    readonly_array,
    unpack_upper_triangle_square,
)

COMPANION_COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1

# SET_ATTITUDE_TARGET type_mask bits (DESIGN.md section 3).
TYPE_MASK_IGNORE_ROLL_RATE = 1
TYPE_MASK_IGNORE_PITCH_RATE = 2
TYPE_MASK_IGNORE_YAW_RATE = 4
TYPE_MASK_IGNORE_BODY_RATES = 1 | 2 | 4
TYPE_MASK_THRUST_BODY_SET = 32
TYPE_MASK_THROTTLE_IGNORE = 64
TYPE_MASK_ATTITUDE_IGNORE = 128
# Attitude + collective thrust, body rates ignored: what the Robust EPC output maps to.
DEFAULT_ATTITUDE_TYPE_MASK = TYPE_MASK_IGNORE_BODY_RATES

PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODE_AUTO = 4
PX4_AUTO_SUB_MODE_LOITER = 3
PX4_AUTO_SUB_MODE_LAND = 6
ARDUCOPTER_MODE_GUIDED_NOGPS = 20
ARDUCOPTER_MODE_ALT_HOLD = 2
ARDUCOPTER_MODE_LOITER = 5
ARDUCOPTER_MODE_LAND = 9

PX4_MAIN_MODES = {
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
    7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION",
}
PX4_AUTO_SUB_MODES = {
    1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
    9: "PRECLAND", 10: "VTOL_TAKEOFF",
}
ARDUCOPTER_MODES = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
    17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
    22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL",
}

# Local frames of an ODOMETRY pose. 14, 16 and 18 are the NED frames MAVLink has since retired
# (MOCAP_NED, VISION_NED, ESTIM_NED; "reserved" in today's enum), which older VIO and
# motion-capture bridges (MAVROS, PX4 <= 1.13 setups) still send: all three are local NED
# with the source's own origin, as LOCAL_NED is here.
LEGACY_NED_FRAMES = (14, 16, 18)
LEGACY_ENU_FRAMES = (15, 17, 19)    # MOCAP_ENU, VISION_ENU, ESTIM_ENU: not accepted
_POSE_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD, *LEGACY_NED_FRAMES)
_BODY_FRD = mavlink.MAV_FRAME_BODY_FRD


class DecodeError(ValueError):
    """A consumed message type whose content cannot be represented (e.g. unsupported frame)."""


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def _square_view(arr: np.ndarray, start: int, square: tuple | None, n: int):
    """(n, n) view of ``arr[start:start + n * n]`` when ``square`` is not None, and the next
    start (covariances ride in their message's one array)."""
    if square is None:
        return None, start
    stop = start + n * n
    return arr[start:stop].reshape(n, n), stop


_NAN_QUAT = (math.nan, math.nan, math.nan, math.nan)


def unit_quat(q_wxyz) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of ``q_wxyz`` (4,) as plain floats; NaN when zero or
    non-finite."""
    w, x, y, z = q_wxyz
    w, x, y, z = float(w), float(x), float(y), float(z)
    n2 = w * w + x * x + y * y + z * z
    if not (math.isfinite(n2) and n2 > 1e-18):
        return _NAN_QUAT
    inv = 1.0 / math.sqrt(n2)
    return w * inv, x * inv, y * inv, z * inv


def _rotation_rows(q_wxyz) -> tuple[float, ...]:
    """Row-major 9 floats of the rotation body -> local of ``q_wxyz`` (normalized first)."""
    w, x, y, z = unit_quat(q_wxyz)
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )


def quat_to_rotmat(q_wxyz) -> np.ndarray:
    """Rotation matrix (3, 3) body -> local of the quaternion ``q_wxyz`` (4,).

    The quaternion is normalized first; a zero or non-finite quaternion gives NaNs.
    """
    return np.array(_rotation_rows(q_wxyz)).reshape(3, 3)


def normalize_quat(q_wxyz) -> np.ndarray:
    """Unit quaternion (4,) (w, x, y, z) of ``q_wxyz``; NaN (4,) when zero or non-finite."""
    return np.array(unit_quat(q_wxyz))


# --------------------------------------------------------------------------- decoded types


@dataclass(frozen=True, slots=True)
class Odometry:
    """ODOMETRY (331), position and velocity in the local NED frame.

    Attributes
    ----------
    time_usec : int
        Sender timestamp (us, boot or epoch).
    frame_id, child_frame_id : int
        MAV_FRAME of the pose and of the velocity as sent (LOCAL_NED/LOCAL_FRD, BODY_FRD).
    pos_ned_m : ndarray (3,)
    q_wxyz : ndarray (4,)
        Attitude body FRD -> local NED, normalized; NaN when not sent.
    vel_ned_m_s : ndarray (3,)
        Linear velocity in NED. When ``child_frame_id`` is BODY_FRD (or the retired BODY_NED,
        which is BODY_FRD for velocities) the sent body velocity is rotated by ``q_wxyz`` (NaN
        if the attitude is unknown).
    rates_frd_rad_s : ndarray (3,)
        Body angular rates (roll, pitch, yaw speed).
    pose_cov : ndarray (6, 6) or None
        Covariance of (x, y, z, roll, pitch, yaw); see ``pose_cov_info``.
    vel_cov : ndarray (6, 6) or None
        Covariance of (vx, vy, vz, rollspeed, pitchspeed, yawspeed), linear block expressed in
        NED (rotated with the velocity when it was sent in BODY_FRD).
    reset_counter : int
        Incremented by the estimator on a discontinuity (reset).
    quality_pct : int
        As sent; MAVLink: -1 = the odometry failed, 0 = unknown, 1 = worst .. 100 = best
        (the autopilot's rules in ``link.measurement_noise`` map 0 and -1 to the worst sigma;
        the position source's treat 0 as "says nothing"). The LOCAL_POSITION_NED assembly
        sets -1 (no quality in those messages).
    estimator_type : int
        MAV_ESTIMATOR_TYPE.
    """

    time_usec: int
    frame_id: int
    child_frame_id: int
    pos_ned_m: np.ndarray
    q_wxyz: np.ndarray
    vel_ned_m_s: np.ndarray
    rates_frd_rad_s: np.ndarray
    pose_cov: np.ndarray | None
    pose_cov_info: CovarianceInfo
    vel_cov: np.ndarray | None
    vel_cov_info: CovarianceInfo
    reset_counter: int
    quality_pct: int
    estimator_type: int
    src_system: int = 0
    src_component: int = 0


@dataclass(frozen=True, slots=True)
class LocalPositionNed:
    """LOCAL_POSITION_NED (32): the autopilot's EKF position and velocity in local NED.

    ArduPilot's state message (and the lockstep step marker of the bundled plant's ArduPilot
    flavour). It carries no covariance, attitude or reset counter: see
    :mod:`repc_companion.link.state_source`.

    Attributes
    ----------
    time_boot_ms : int
        Sender's time since boot (ms), as sent.
    time_usec : int
        The same instant in us (``time_boot_ms * 1000``, boot clock).
    pos_ned_m : ndarray (3,)
    vel_ned_m_s : ndarray (3,)
        NaN fields are kept as NaN (the cycle treats a non-finite state as absent).
    """

    time_boot_ms: int
    time_usec: int
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    src_system: int = 0
    src_component: int = 0


@dataclass(frozen=True, slots=True)
class LocalPositionNedCov:
    """LOCAL_POSITION_NED_COV (64).

    ``cov`` is (9, 9) over (x, y, z, vx, vy, vz, ax, ay, az), rebuilt from the 45-float upper
    triangle, or None when unknown (see ``cov_info``).
    """

    time_usec: int
    estimator_type: int
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    acc_ned_m_s2: np.ndarray
    cov: np.ndarray | None
    cov_info: CovarianceInfo
    src_system: int = 0
    src_component: int = 0


@dataclass(frozen=True, slots=True)
class VisionPositionEstimate:
    """VISION_POSITION_ESTIMATE (102): a vision or motion-capture source's pose, what ArduPilot
    VIO bridges send instead of ODOMETRY (the position source's own report, sect. 2.3).

    Attributes
    ----------
    usec : int
        Sender timestamp (us, boot or epoch).
    pos_ned_m : ndarray (3,)
        Local position; MAVLink gives this message no frame field: local NED.
    rpy_rad : ndarray (3,)
        Roll, pitch, yaw as sent.
    pose_cov : ndarray (6, 6) or None
        Covariance of (x, y, z, roll, pitch, yaw) from the 21-float upper triangle (a MAVLink
        2 extension: a sender without it reads as all zeros); see ``pose_cov_info``.
    reset_counter : int
        Incremented by the source on a discontinuity (MAVLink 2 extension, 0 without it).
    """

    usec: int
    pos_ned_m: np.ndarray
    rpy_rad: np.ndarray
    pose_cov: np.ndarray | None
    pose_cov_info: CovarianceInfo
    reset_counter: int
    src_system: int = 0
    src_component: int = 0


@dataclass(frozen=True, slots=True)
class VisionSpeedEstimate:
    """VISION_SPEED_ESTIMATE (103): the vision source's velocity.

    ``vel_ned_m_s`` (3,) in local NED; ``vel_cov`` (3, 3) or None from the 9-float row-major
    matrix (its upper triangle is read; MAVLink 2 extension, all zeros without it);
    ``reset_counter`` as in :class:`VisionPositionEstimate`.
    """

    usec: int
    vel_ned_m_s: np.ndarray
    vel_cov: np.ndarray | None
    vel_cov_info: CovarianceInfo
    reset_counter: int
    src_system: int = 0
    src_component: int = 0


@dataclass(frozen=True, slots=True)
class AttitudeQuaternion:
    """ATTITUDE_QUATERNION (31): ``q_wxyz`` (4,) body FRD -> NED, rates (3,) rad/s FRD."""

    time_boot_ms: int
    q_wxyz: np.ndarray
    rates_frd_rad_s: np.ndarray
    src_system: int = 0
    src_component: int = 0


# EKF_STATUS_REPORT flag bits (ArduPilot EKF_STATUS_FLAGS).
EKF_ATTITUDE = 1
EKF_VELOCITY_HORIZ = 2
EKF_VELOCITY_VERT = 4
EKF_POS_HORIZ_REL = 8
EKF_POS_HORIZ_ABS = 16
EKF_POS_VERT_ABS = 32
EKF_POS_VERT_AGL = 64
EKF_CONST_POS_MODE = 128
EKF_PRED_POS_HORIZ_REL = 256
EKF_PRED_POS_HORIZ_ABS = 512
EKF_UNINITIALIZED = 1024
EKF_GPS_GLITCH = 32768


@dataclass(frozen=True, slots=True)
class EkfStatusReport:
    """EKF_STATUS_REPORT (193, ArduPilot): flags and *normalized* variances (not SI).

    A normalized variance is the innovation test ratio: < 0.5 good, >= 1 the measurement is
    being rejected. ``airspeed_variance`` is NaN when the sender omitted the extension.
    """

    flags: int
    velocity_variance: float
    pos_horiz_variance: float
    pos_vert_variance: float
    compass_variance: float
    terrain_alt_variance: float
    airspeed_variance: float
    src_system: int = 0
    src_component: int = 0

    def has(self, mask: int) -> bool:
        """True when every bit of ``mask`` is set in ``flags``."""
        return (self.flags & mask) == mask

    @property
    def velocity_ok(self) -> bool:
        return self.has(EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_VELOCITY_VERT) and not (
            self.flags & EKF_UNINITIALIZED
        )

    @property
    def position_rel_ok(self) -> bool:
        return self.velocity_ok and self.has(EKF_POS_HORIZ_REL) and not (
            self.flags & EKF_CONST_POS_MODE
        )


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT (0) with the autopilot flavour and mode decoded.

    ``flavour`` is "px4", "ardupilot" or "other". For PX4 ``px4_main_mode`` / ``px4_sub_mode``
    come from ``custom_mode`` bits 16-23 / 24-31; for ArduPilot ``ardupilot_mode`` is
    ``custom_mode`` (Copter numbering). ``mode_name`` is e.g. "OFFBOARD", "AUTO.LOITER",
    "GUIDED_NOGPS" or "" when unknown.
    """

    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    mavlink_version: int
    flavour: str
    px4_main_mode: int
    px4_sub_mode: int
    ardupilot_mode: int
    mode_name: str
    src_system: int = 0
    src_component: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def is_autopilot(self) -> bool:
        """A flight controller's heartbeat (not a GCS, companion, gimbal...)."""
        return self.autopilot != mavlink.MAV_AUTOPILOT_INVALID and self.type not in (
            mavlink.MAV_TYPE_GCS,
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_TYPE_GIMBAL,
            mavlink.MAV_TYPE_ADSB,
        )

    @property
    def in_offboard(self) -> bool:
        """PX4 OFFBOARD or ArduPilot GUIDED_NOGPS: the companion is in control."""
        if self.flavour == "px4":
            return self.px4_main_mode == PX4_MAIN_MODE_OFFBOARD
        if self.flavour == "ardupilot":
            return self.ardupilot_mode == ARDUCOPTER_MODE_GUIDED_NOGPS
        return False


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK (77). ``result`` is MAV_RESULT (0 accepted, 5 in progress)."""

    command: int
    result: int
    progress: int
    result_param2: int
    target_system: int
    target_component: int
    src_system: int = 0
    src_component: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    @property
    def in_progress(self) -> bool:
        return self.result == mavlink.MAV_RESULT_IN_PROGRESS

    @property
    def result_name(self) -> str:
        entry = mavlink.enums["MAV_RESULT"].get(self.result)
        return entry.name if entry is not None else f"MAV_RESULT_{self.result}"


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """SET_ATTITUDE_TARGET (82) as sent by us (decoded for tests and the plant side)."""

    time_boot_ms: int
    target_system: int
    target_component: int
    type_mask: int
    q_wxyz: np.ndarray
    body_rates_frd_rad_s: np.ndarray
    thrust_norm: float
    src_system: int = 0
    src_component: int = 0


@dataclass(frozen=True, slots=True)
class CommandLong:
    """COMMAND_LONG (76). ``params`` has 7 floats."""

    target_system: int
    target_component: int
    command: int
    confirmation: int
    params: tuple[float, ...]
    src_system: int = 0
    src_component: int = 0


# MAV_PARAM_TYPE: the integer types (UINT8 .. INT32; 64-bit ones do not fit the float field).
PARAM_INT_TYPES = frozenset(range(1, 7))
PARAM_TYPE_INT32 = mavlink.MAV_PARAM_TYPE_INT32  # 6
PARAM_TYPE_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32  # 9
#: How each flavour carries integer parameters in PARAM_VALUE's float field: PX4 copies the
#: integer's bytes into the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), ArduPilot
#: casts the integer to a float (PARAM_ENCODE_C_CAST).
PARAM_ENCODINGS = {"px4": "bytewise", "ardupilot": "c_cast"}
_PARAM_ID_LEN = 16


def _param_encoding(flavour: str) -> str:
    try:
        return PARAM_ENCODINGS[flavour]
    except KeyError:
        raise ValueError(f"no parameter encoding for autopilot flavour {flavour!r}") from None


def param_wire_to_value(wire: float, param_type: int, flavour: str) -> float:
    """The parameter's value from PARAM_VALUE/PARAM_SET's float field.

    Integer types (UINT8 .. INT32) are bytewise for PX4 (the float's 4 bytes are the integer,
    little endian; signed for INT8/16/32, unsigned otherwise) and a cast for ArduPilot; REAL32
    is the float itself. Never raises on a bad number (NaN stays NaN for a cast).

    Limit: PX4 int32 values whose bits are a signalling NaN as float32 (2139095041 ...
    2143289343 and -8388607 ... -4194305) come out quieted, because pymavlink widens the field
    to a Python float; no parameter the daemon reads is near them.
    """
    wire = float(wire)
    if param_type not in PARAM_INT_TYPES or _param_encoding(flavour) == "c_cast":
        return wire
    raw = struct.pack("<f", wire)
    signed = param_type in (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT16,
                            mavlink.MAV_PARAM_TYPE_INT32)
    return float(struct.unpack("<i" if signed else "<I", raw)[0])


def param_value_to_wire(value: float, param_type: int, flavour: str) -> float:
    """Inverse of :func:`param_wire_to_value` (for PARAM_SET, tests and peers).

    Raises
    ------
    ValueError
        An integer type with a non-finite or out-of-range value, or an unknown flavour.
    """
    encoding = _param_encoding(flavour)
    if param_type not in PARAM_INT_TYPES:
        return float(value)
    if not math.isfinite(value) or value != int(value):
        raise ValueError(f"integer parameter value must be a whole number, got {value!r}")
    if encoding == "c_cast":
        return float(int(value))
    n = int(value)
    if not -(2**31) <= n < 2**32:
        raise ValueError(f"integer parameter value out of 32-bit range, got {value!r}")
    return struct.unpack("<f", struct.pack("<I", n & 0xFFFFFFFF))[0]


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


@dataclass(frozen=True, slots=True)
class ParamValue:
    """PARAM_VALUE (22): one parameter as the autopilot reports it.

    ``wire_value`` is the float field as sent; the number it stands for depends on the
    autopilot's encoding of integer types: :meth:`value` (``flavour`` "px4" or "ardupilot").
    """

    param_id: str
    wire_value: float
    param_type: int
    param_count: int
    param_index: int
    src_system: int = 0
    src_component: int = 0

    @property
    def is_integer(self) -> bool:
        return self.param_type in PARAM_INT_TYPES

    def value(self, flavour: str) -> float:
        """The parameter's value as a float (integers decoded per ``flavour``)."""
        return param_wire_to_value(self.wire_value, self.param_type, flavour)


@dataclass(frozen=True, slots=True)
class ParamRequestRead:
    """PARAM_REQUEST_READ (20) as sent by us (``param_index`` -1: by ``param_id``)."""

    target_system: int
    target_component: int
    param_id: str
    param_index: int
    src_system: int = 0
    src_component: int = 0


Decoded = (
    Odometry | LocalPositionNed | LocalPositionNedCov | AttitudeQuaternion | EkfStatusReport
    | Heartbeat | CommandAck | AttitudeTarget | CommandLong | ParamValue | ParamRequestRead
    | VisionPositionEstimate | VisionSpeedEstimate
)


# --------------------------------------------------------------------------- decoders


def _src(msg) -> tuple[int, int]:
    return msg.get_srcSystem(), msg.get_srcComponent()


def decode_heartbeat_mode(autopilot: int, custom_mode: int) -> tuple[str, int, int, int, str]:
    """(flavour, px4_main, px4_sub, ardupilot_mode, mode_name) from HEARTBEAT fields."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main, "")
        if main == PX4_MAIN_MODE_AUTO and sub in PX4_AUTO_SUB_MODES:
            name = f"AUTO.{PX4_AUTO_SUB_MODES[sub]}"
        return "px4", main, sub, -1, name
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot", -1, -1, custom_mode, ARDUCOPTER_MODES.get(custom_mode, "")
    return "other", -1, -1, -1, ""


# Builders: one per hot message, from the field values. The pymavlink decoders below and the
# frame decoders of :mod:`repc_companion.link.frames` both call them (plain floats in, one
# array per dataclass: the vector fields are read-only views of it).


def _rotate(rows: tuple[float, ...], v) -> tuple[float, float, float]:
    """``R v`` for the row-major rotation ``rows`` (9,) and ``v`` (3,), plain floats."""
    x, y, z = v
    return (rows[0] * x + rows[1] * y + rows[2] * z,
            rows[3] * x + rows[4] * y + rows[5] * z,
            rows[6] * x + rows[7] * y + rows[8] * z)


def _mat3(a, b) -> tuple[float, ...]:
    """``A B`` of row-major 3 x 3 ``a``, ``b`` (9,), plain floats."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


def _transpose3(a) -> tuple[float, ...]:
    return a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]


_LINEAR_BLOCK = operator.itemgetter(0, 1, 2, 6, 7, 8, 12, 13, 14)
_CROSS_BLOCK = operator.itemgetter(3, 4, 5, 9, 10, 11, 15, 16, 17)


def _rotate_velocity_cov(square: tuple[float, ...], rows: tuple[float, ...]) -> tuple:
    """Covariance of (v, w), ``square`` (36,) row-major, with v rotated by ``rows`` (9,):
    linear block R S R^T, cross blocks R S_vw and its transpose, angular block as is."""
    c = square
    lin = _mat3(_mat3(rows, _LINEAR_BLOCK(c)), _transpose3(rows))
    x = _mat3(rows, _CROSS_BLOCK(c))
    return (*lin[0:3], *x[0:3], *lin[3:6], *x[3:6], *lin[6:9], *x[6:9],
            x[0], x[3], x[6], *c[21:24], x[1], x[4], x[7], *c[27:30], x[2], x[5], x[8], *c[33:36])


#: Velocity frames rotated to NED by the attitude: BODY_FRD, and the retired BODY_NED, which
#: MAVLink defines as BODY_FRD for velocities ("Same as MAV_FRAME_BODY_FRD when used with
#: velocity/acceleration values"; PX4 reads both as body FRD).
_BODY_VELOCITY_FRAMES = (_BODY_FRD, mavlink.MAV_FRAME_BODY_NED)
_VELOCITY_FRAMES_AS_SENT = (*_POSE_FRAMES, 0)


def _unsupported_frame(field: str, frame: int) -> str:
    """The DecodeError text for an ODOMETRY frame this decoder does not take."""
    if frame in LEGACY_ENU_FRAMES:
        return (f"ODOMETRY {field} {frame} is an ENU frame (legacy MOCAP/VISION/ESTIM_ENU): "
                "send NED (LOCAL_NED, LOCAL_FRD)")
    if field == "frame_id":
        return (f"ODOMETRY frame_id {frame} not LOCAL_NED/LOCAL_FRD (or the legacy NED "
                "frames 14, 16, 18)")
    return f"ODOMETRY child_frame_id {frame} not supported"


def odometry_from_fields(time_usec, frame_id, child_frame_id, pos_m, q_wxyz, vel_m_s,
                         rates_frd_rad_s, pose_cov_tri, vel_cov_tri, reset_counter,
                         estimator_type, quality, src_system=0, src_component=0) -> Odometry:
    """:class:`Odometry` from the field values of an ODOMETRY (331).

    Parameters
    ----------
    time_usec, frame_id, child_frame_id, reset_counter, estimator_type, quality : int
        As sent.
    pos_m : sequence of float (3,)
        x, y, z in ``frame_id`` (LOCAL_NED or LOCAL_FRD, or a legacy NED frame:
        :data:`LEGACY_NED_FRAMES`).
    q_wxyz : sequence of float (4,)
        Attitude as sent (normalized here; NaN when zero or non-finite).
    vel_m_s : sequence of float (3,)
        vx, vy, vz in ``child_frame_id`` (BODY_FRD and BODY_NED are rotated to NED by
        ``q_wxyz``).
    rates_frd_rad_s : sequence of float (3,)
    pose_cov_tri, vel_cov_tri : sequence of float (21,)
        Upper triangles of the 6 x 6 covariances.
    src_system, src_component : int

    Raises
    ------
    DecodeError
        ``frame_id`` not LOCAL_NED/LOCAL_FRD/legacy NED, or an unsupported
        ``child_frame_id``.
    """
    if frame_id not in _POSE_FRAMES:
        raise DecodeError(_unsupported_frame("frame_id", frame_id))
    q = unit_quat(q_wxyz)
    vel_sq, vel_info = unpack_upper_triangle_square(vel_cov_tri, 6)
    if child_frame_id in _BODY_VELOCITY_FRAMES:
        rows = _rotation_rows(q)
        vel_m_s = _rotate(rows, vel_m_s)
        if vel_sq is not None:
            vel_sq = _rotate_velocity_cov(vel_sq, rows)
    elif child_frame_id not in _VELOCITY_FRAMES_AS_SENT:
        raise DecodeError(_unsupported_frame("child_frame_id", child_frame_id))
    pose_sq, pose_info = unpack_upper_triangle_square(pose_cov_tri, 6)
    arr = readonly_array((*pos_m, *q, *vel_m_s, *rates_frd_rad_s, *(pose_sq or ()),
                          *(vel_sq or ())))
    pose_cov, k = _square_view(arr, 13, pose_sq, 6)
    vel_cov, _ = _square_view(arr, k, vel_sq, 6)
    return Odometry(  # positional (cheaper on the latency path): the dataclass's field order
        int(time_usec), int(frame_id), int(child_frame_id),
        arr[0:3], arr[3:7], arr[7:10], arr[10:13],  # pos_ned_m, q_wxyz, vel_ned_m_s, rates
        pose_cov, pose_info, vel_cov, vel_info,
        int(reset_counter), int(quality), int(estimator_type),  # quality_pct, estimator_type
        src_system, src_component,
    )


def local_position_ned_from_fields(time_boot_ms, pos_ned_m, vel_ned_m_s, src_system=0,
                                   src_component=0) -> LocalPositionNed:
    """:class:`LocalPositionNed` from LOCAL_POSITION_NED (32): ``pos_ned_m`` (3,) x, y, z and
    ``vel_ned_m_s`` (3,) vx, vy, vz as sent."""
    t_ms = int(time_boot_ms)
    arr = readonly_array((*pos_ned_m, *vel_ned_m_s))
    # positional (cheaper on the latency path): time_boot_ms, time_usec, pos, vel, src
    return LocalPositionNed(t_ms, t_ms * 1000, arr[0:3], arr[3:6], src_system, src_component)


def local_position_ned_cov_from_fields(time_usec, estimator_type, pos_ned_m, vel_ned_m_s,
                                       acc_ned_m_s2, cov_tri, src_system=0,
                                       src_component=0) -> LocalPositionNedCov:
    """:class:`LocalPositionNedCov` from LOCAL_POSITION_NED_COV (64): vectors (3,) each,
    ``cov_tri`` (45,) the upper triangle of the 9 x 9 covariance."""
    square, info = unpack_upper_triangle_square(cov_tri, 9)
    arr = readonly_array((*pos_ned_m, *vel_ned_m_s, *acc_ned_m_s2, *(square or ())))
    cov, _ = _square_view(arr, 9, square, 9)
    return LocalPositionNedCov(
        time_usec=int(time_usec),
        estimator_type=int(estimator_type),
        pos_ned_m=arr[0:3],
        vel_ned_m_s=arr[3:6],
        acc_ned_m_s2=arr[6:9],
        cov=cov,
        cov_info=info,
        src_system=src_system,
        src_component=src_component,
    )


def vision_position_from_fields(usec, pos_ned_m, rpy_rad, cov_tri, reset_counter,
                               src_system=0, src_component=0) -> VisionPositionEstimate:
    """:class:`VisionPositionEstimate` from VISION_POSITION_ESTIMATE (102): ``pos_ned_m`` (3,)
    x, y, z, ``rpy_rad`` (3,) roll, pitch, yaw, ``cov_tri`` (21,) the pose covariance's upper
    triangle."""
    square, info = unpack_upper_triangle_square(cov_tri, 6)
    arr = readonly_array((*pos_ned_m, *rpy_rad, *(square or ())))
    cov, _ = _square_view(arr, 6, square, 6)
    return VisionPositionEstimate(int(usec), arr[0:3], arr[3:6], cov, info, int(reset_counter),
                                  src_system, src_component)


_UPPER3 = operator.itemgetter(0, 1, 2, 4, 5, 8)   # row-major 3 x 3 -> its upper triangle


def vision_speed_from_fields(usec, vel_ned_m_s, cov_rows, reset_counter, src_system=0,
                             src_component=0) -> VisionSpeedEstimate:
    """:class:`VisionSpeedEstimate` from VISION_SPEED_ESTIMATE (103): ``vel_ned_m_s`` (3,),
    ``cov_rows`` (9,) the row-major 3 x 3 covariance (its upper triangle is used: MAVLink's
    unknown marker, NaN in the first element, is the same)."""
    square, info = unpack_upper_triangle_square(_UPPER3(tuple(cov_rows)), 3)
    arr = readonly_array((*vel_ned_m_s, *(square or ())))
    cov, _ = _square_view(arr, 3, square, 3)
    return VisionSpeedEstimate(int(usec), arr[0:3], cov, info, int(reset_counter), src_system,
                               src_component)


def attitude_quaternion_from_fields(time_boot_ms, q_wxyz, rates_frd_rad_s, src_system=0,
                                    src_component=0) -> AttitudeQuaternion:
    """:class:`AttitudeQuaternion` from ATTITUDE_QUATERNION (31): ``q_wxyz`` (4,) q1..q4 as
    sent (not normalized), ``rates_frd_rad_s`` (3,)."""
    arr = readonly_array((*q_wxyz, *rates_frd_rad_s))
    # positional (cheaper on the latency path): time_boot_ms, q_wxyz, rates, src
    return AttitudeQuaternion(int(time_boot_ms), arr[0:4], arr[4:7], src_system, src_component)


def ekf_status_from_fields(flags, velocity_variance, pos_horiz_variance, pos_vert_variance,
                           compass_variance, terrain_alt_variance, airspeed_variance,
                           src_system=0, src_component=0) -> EkfStatusReport:
    """:class:`EkfStatusReport` from EKF_STATUS_REPORT (193) (normalized variances)."""
    return EkfStatusReport(
        flags=int(flags),
        velocity_variance=float(velocity_variance),
        pos_horiz_variance=float(pos_horiz_variance),
        pos_vert_variance=float(pos_vert_variance),
        compass_variance=float(compass_variance),
        terrain_alt_variance=float(terrain_alt_variance),
        airspeed_variance=float(airspeed_variance),
        src_system=src_system,
        src_component=src_component,
    )


def heartbeat_from_fields(type, autopilot, base_mode, custom_mode, system_status,
                          mavlink_version, src_system=0, src_component=0) -> Heartbeat:
    """:class:`Heartbeat` from HEARTBEAT (0), flavour and mode decoded."""
    flavour, main, sub, ap_mode, name = decode_heartbeat_mode(autopilot, custom_mode)
    return Heartbeat(
        type=int(type),
        autopilot=int(autopilot),
        base_mode=int(base_mode),
        custom_mode=int(custom_mode),
        system_status=int(system_status),
        mavlink_version=int(mavlink_version),
        flavour=flavour,
        px4_main_mode=main,
        px4_sub_mode=sub,
        ardupilot_mode=ap_mode,
        mode_name=name,
        src_system=src_system,
        src_component=src_component,
    )


def _decode_odometry(msg) -> Odometry:
    return odometry_from_fields(
        msg.time_usec, msg.frame_id, msg.child_frame_id, (msg.x, msg.y, msg.z), msg.q,
        (msg.vx, msg.vy, msg.vz), (msg.rollspeed, msg.pitchspeed, msg.yawspeed),
        msg.pose_covariance, msg.velocity_covariance, msg.reset_counter, msg.estimator_type,
        msg.quality, *_src(msg))


def _decode_lpn(msg) -> LocalPositionNed:
    return local_position_ned_from_fields(
        msg.time_boot_ms, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), *_src(msg))


def _decode_lpn_cov(msg) -> LocalPositionNedCov:
    return local_position_ned_cov_from_fields(
        msg.time_usec, msg.estimator_type, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
        (msg.ax, msg.ay, msg.az), msg.covariance, *_src(msg))


def _decode_vision_position(msg) -> VisionPositionEstimate:
    return vision_position_from_fields(
        msg.usec, (msg.x, msg.y, msg.z), (msg.roll, msg.pitch, msg.yaw), msg.covariance,
        msg.reset_counter, *_src(msg))


def _decode_vision_speed(msg) -> VisionSpeedEstimate:
    return vision_speed_from_fields(
        msg.usec, (msg.x, msg.y, msg.z), msg.covariance, msg.reset_counter, *_src(msg))


def _decode_att_q(msg) -> AttitudeQuaternion:
    return attitude_quaternion_from_fields(
        msg.time_boot_ms, (msg.q1, msg.q2, msg.q3, msg.q4),
        (msg.rollspeed, msg.pitchspeed, msg.yawspeed), *_src(msg))


def _decode_ekf(msg) -> EkfStatusReport:
    return ekf_status_from_fields(
        msg.flags, msg.velocity_variance, msg.pos_horiz_variance, msg.pos_vert_variance,
        msg.compass_variance, msg.terrain_alt_variance,
        getattr(msg, "airspeed_variance", math.nan), *_src(msg))


def _decode_heartbeat(msg) -> Heartbeat:
    return heartbeat_from_fields(msg.type, msg.autopilot, msg.base_mode, msg.custom_mode,
                                 msg.system_status, msg.mavlink_version, *_src(msg))


def _decode_ack(msg) -> CommandAck:
    s, c = _src(msg)
    return CommandAck(
        command=int(msg.command),
        result=int(msg.result),
        progress=int(msg.progress),
        result_param2=int(msg.result_param2),
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
        src_system=s,
        src_component=c,
    )


def _decode_att_target(msg) -> AttitudeTarget:
    s, c = _src(msg)
    return AttitudeTarget(
        time_boot_ms=int(msg.time_boot_ms),
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
        type_mask=int(msg.type_mask),
        q_wxyz=_ro(msg.q),
        body_rates_frd_rad_s=_ro([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]),
        thrust_norm=float(msg.thrust),
        src_system=s,
        src_component=c,
    )


def _decode_command_long(msg) -> CommandLong:
    s, c = _src(msg)
    return CommandLong(
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
        command=int(msg.command),
        confirmation=int(msg.confirmation),
        params=(msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                msg.param7),
        src_system=s,
        src_component=c,
    )


def _decode_param_value(msg) -> ParamValue:
    s, c = _src(msg)
    return ParamValue(
        param_id=_param_id(msg.param_id),
        wire_value=float(msg.param_value),
        param_type=int(msg.param_type),
        param_count=int(msg.param_count),
        param_index=int(msg.param_index),
        src_system=s,
        src_component=c,
    )


def _decode_param_request_read(msg) -> ParamRequestRead:
    s, c = _src(msg)
    return ParamRequestRead(
        target_system=int(msg.target_system),
        target_component=int(msg.target_component),
        param_id=_param_id(msg.param_id),
        param_index=int(msg.param_index),
        src_system=s,
        src_component=c,
    )


_DECODERS = {
    "ODOMETRY": _decode_odometry,
    "LOCAL_POSITION_NED": _decode_lpn,
    "LOCAL_POSITION_NED_COV": _decode_lpn_cov,
    "ATTITUDE_QUATERNION": _decode_att_q,
    "EKF_STATUS_REPORT": _decode_ekf,
    "HEARTBEAT": _decode_heartbeat,
    "COMMAND_ACK": _decode_ack,
    "SET_ATTITUDE_TARGET": _decode_att_target,
    "COMMAND_LONG": _decode_command_long,
    "PARAM_VALUE": _decode_param_value,
    "PARAM_REQUEST_READ": _decode_param_request_read,
    "VISION_POSITION_ESTIMATE": _decode_vision_position,
    "VISION_SPEED_ESTIMATE": _decode_vision_speed,
}

CONSUMED_TYPES = frozenset(_DECODERS)


def decode(msg) -> Decoded | None:
    """pymavlink message -> our dataclass; None for types we do not consume (and BAD_DATA).

    Raises
    ------
    DecodeError
        A consumed type whose content cannot be represented (e.g. an unsupported frame).
    """
    fn = _DECODERS.get(msg.get_type())
    return None if fn is None else fn(msg)


# --------------------------------------------------------------------------- encoders


def _check_q_numpy(q_wxyz) -> tuple[float, float, float, float]:
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q_wxyz must be 4 finite floats, got {q_wxyz!r}")
    return _unit_setpoint_quat(*q.tolist())


def _unit_setpoint_quat(w: float, x: float, y: float, z: float):
    norm = math.sqrt(w * w + x * x + y * y + z * z)  # the sum order of numpy's q @ q
    if norm < 1e-6:
        raise ValueError("q_wxyz has zero norm")
    return w / norm, x / norm, y / norm, z / norm


def _check_q(q_wxyz) -> tuple[float, float, float, float]:
    """``q_wxyz`` (4,) normalized, plain floats. Lists, tuples and arrays (4,) of numbers take
    the plain path; anything else (and whatever ``float`` refuses) goes through
    ``np.asarray``: the same acceptance and errors as before.

    Raises
    ------
    ValueError
        Not 4 finite numbers, or a norm below 1e-6.
    """
    kind = type(q_wxyz)
    if not (kind is list or kind is tuple or (kind is np.ndarray and q_wxyz.shape == (4,))):
        return _check_q_numpy(q_wxyz)
    try:
        w, x, y, z = q_wxyz
        w, x, y, z = float(w), float(x), float(y), float(z)
    except (TypeError, ValueError):
        return _check_q_numpy(q_wxyz)
    if w - w != 0.0 or x - x != 0.0 or y - y != 0.0 or z - z != 0.0:  # NaN or inf
        raise ValueError(f"q_wxyz must be 4 finite floats, got {q_wxyz!r}")
    return _unit_setpoint_quat(w, x, y, z)


_ZERO_RATES = (0.0, 0.0, 0.0)


def attitude_target_values(q_wxyz, thrust_norm: float, type_mask: int = DEFAULT_ATTITUDE_TYPE_MASK,
                           body_rates_frd_rad_s=_ZERO_RATES):
    """The checked wire values of a SET_ATTITUDE_TARGET: (q (4,), rates (3,), thrust).

    ``q`` is ``q_wxyz`` normalized, ``thrust`` is ``thrust_norm`` clipped to [0, 1], as plain
    floats. Shared by :func:`encode_set_attitude_target` and the connection's frame packer.

    Raises
    ------
    ValueError
        Non-finite quaternion/thrust/rates, zero quaternion, or THRUST_BODY_SET in type_mask.
    """
    if type_mask & TYPE_MASK_THRUST_BODY_SET:
        raise ValueError("THRUST_BODY_SET needs thrust_body, which this pymavlink lacks")
    if not math.isfinite(thrust_norm):
        raise ValueError(f"thrust_norm must be finite, got {thrust_norm!r}")
    if body_rates_frd_rad_s is _ZERO_RATES:
        rates = _ZERO_RATES
    else:
        rates = tuple(float(r) for r in body_rates_frd_rad_s)
        if len(rates) != 3 or not all(math.isfinite(r) for r in rates):
            raise ValueError(
                f"body rates must be 3 finite floats, got {body_rates_frd_rad_s!r}")
    return _check_q(q_wxyz), rates, min(1.0, max(0.0, float(thrust_norm)))


def encode_set_attitude_target(
    q_wxyz,
    thrust_norm: float,
    target_system: int,
    target_component: int = AUTOPILOT_COMPONENT_ID,
    type_mask: int = DEFAULT_ATTITUDE_TYPE_MASK,
    time_boot_ms: int = 0,
    body_rates_frd_rad_s=_ZERO_RATES,
):
    """SET_ATTITUDE_TARGET with attitude ``q_wxyz`` (4,) body FRD -> NED and thrust 0..1.

    ``thrust_norm`` is clipped to [0, 1]. THRUST_BODY_SET (32) is refused: pymavlink 2.4.50
    has no ``thrust_body`` field, so the autopilot would read a zero thrust vector.

    Raises
    ------
    ValueError
        Non-finite quaternion/thrust/rates, zero quaternion, or THRUST_BODY_SET in type_mask.
    """
    q, rates, thrust = attitude_target_values(q_wxyz, thrust_norm, type_mask,
                                              body_rates_frd_rad_s)
    return mavlink.MAVLink_set_attitude_target_message(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, type_mask,
        list(q), rates[0], rates[1], rates[2], thrust,
    )


def encode_heartbeat(system_status: int = mavlink.MAV_STATE_ACTIVE):
    """HEARTBEAT of the companion: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID.

    The source component (191) is the sending MAVLink object's ``srcComponent``.
    """
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
        system_status, 3,
    )


def encode_command_long(
    target_system: int,
    command: int,
    params=(),
    target_component: int = AUTOPILOT_COMPONENT_ID,
    confirmation: int = 0,
):
    """COMMAND_LONG; ``params`` has up to 7 floats (missing ones are 0)."""
    p = [float(v) for v in params]
    if len(p) > 7:
        raise ValueError(f"COMMAND_LONG takes 7 params, got {len(p)}")
    p += [0.0] * (7 - len(p))
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, command, confirmation & 0xFF, *p
    )


def _check_param_id(name: str) -> bytes:
    raw = name.encode("ascii") if isinstance(name, str) and name.isascii() else b""
    if not raw or len(raw) > _PARAM_ID_LEN or b"\x00" in raw:
        raise ValueError(f"param_id must be 1-{_PARAM_ID_LEN} ASCII characters, got {name!r}")
    return raw


def encode_param_request_read(target_system: int, name: str,
                              target_component: int = AUTOPILOT_COMPONENT_ID):
    """PARAM_REQUEST_READ of the parameter ``name`` (by id: ``param_index`` -1).

    Raises
    ------
    ValueError
        ``name`` empty, longer than 16 characters or not ASCII.
    """
    return mavlink.MAVLink_param_request_read_message(
        target_system, target_component, _check_param_id(name), -1)


def encode_param_value(name: str, value: float, param_type: int, flavour: str,
                       param_count: int = 1, param_index: int = 0):
    """PARAM_VALUE as an autopilot of ``flavour`` sends it (for tests and peers)."""
    return mavlink.MAVLink_param_value_message(
        _check_param_id(name), param_value_to_wire(value, param_type, flavour), param_type,
        param_count, param_index)


# Command parameter sets: (command id, params). Pass to encode_command_long or the
# connection's send_command_long / command.


def cmd_arm(arm: bool, force: bool = False) -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_COMPONENT_ARM_DISARM (400); ``force`` adds the 21196 magic (bypass checks)."""
    return mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0, 21196.0 if force else 0.0)


def cmd_set_mode_px4(main_mode: int, sub_mode: int = 0) -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_DO_SET_MODE (176) for PX4: param1 = 1 (custom mode), param2 main, param3 sub."""
    return mavlink.MAV_CMD_DO_SET_MODE, (
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main_mode), float(sub_mode),
    )


def cmd_px4_offboard() -> tuple[int, tuple[float, ...]]:
    """PX4 OFFBOARD: DO_SET_MODE param1 = 1, param2 = 6."""
    return cmd_set_mode_px4(PX4_MAIN_MODE_OFFBOARD)


def cmd_set_mode_ardupilot(mode: int) -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_DO_SET_MODE (176) for ArduPilot: param1 = 1, param2 = Copter mode number."""
    return mavlink.MAV_CMD_DO_SET_MODE, (
        float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode),
    )


def cmd_ardupilot_guided_nogps() -> tuple[int, tuple[float, ...]]:
    """ArduPilot Copter GUIDED_NOGPS (mode 20)."""
    return cmd_set_mode_ardupilot(ARDUCOPTER_MODE_GUIDED_NOGPS)


def cmd_offboard(flavour: str) -> tuple[int, tuple[float, ...]]:
    """The mode switch that hands control to the companion for this autopilot flavour."""
    if flavour == "px4":
        return cmd_px4_offboard()
    if flavour == "ardupilot":
        return cmd_ardupilot_guided_nogps()
    raise ValueError(f"no offboard mode for autopilot flavour {flavour!r}")


def cmd_set_message_interval(msg_id: int, rate_hz: float) -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_SET_MESSAGE_INTERVAL (511): param2 interval us; rate <= 0 disables (-1)."""
    interval_us = -1.0 if rate_hz <= 0 else round(1e6 / rate_hz)
    return mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), float(interval_us))


def cmd_land() -> tuple[int, tuple[float, ...]]:
    """MAV_CMD_NAV_LAND (21) at the current position (lat/lon/alt NaN = current)."""
    nan = math.nan
    return mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan)


def cmd_hold(flavour: str, ardupilot_mode: int = ARDUCOPTER_MODE_ALT_HOLD):
    """Ask the autopilot to hold on its own: PX4 AUTO.LOITER, ArduPilot ``ardupilot_mode``.

    ArduPilot's default here is ALT_HOLD (2) because LOITER needs a position source the
    GPS-denied vehicle may not have; pass LOITER (5) when it has one.
    """
    if flavour == "px4":
        return cmd_set_mode_px4(PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LOITER)
    if flavour == "ardupilot":
        return cmd_set_mode_ardupilot(ardupilot_mode)
    raise ValueError(f"no hold mode for autopilot flavour {flavour!r}")
