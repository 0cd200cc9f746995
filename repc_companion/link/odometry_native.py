"""Which ODOMETRY (331) builder the UDP fast path runs: compiled or Python (pure).

``repc_companion.link._odometry`` (plain C, ``_odometry.c``) builds the :class:`codec.Odometry`
of a checked MAVLink 2 frame straight from the datagram: payload zero-extension, float32
fields, unit quaternion, the two covariances (unknown, non-finite / negative diagonal,
diagonal-only with NaN or zero off-diagonals), BODY_FRD (and BODY_NED) velocity and covariance
rotated to NED, one read-only float64 array and its views. ``codec.odometry_from_fields`` is
the reference it equals bit for bit (tests/link/test_odometry_native.py); the compiled builder
returns None, and :func:`frames.decode_frame` runs the Python builder, for what it does not do
itself: an unsupported frame (DecodeError), a covariance with a non-zero finite off-diagonal
(the PSD test) and a BODY_FRD velocity with a non-finite component.

``attitude_target_frame(...)`` packs the setpoint that goes back, the unsigned
SET_ATTITUDE_TARGET frame of ``codec.attitude_target_values`` and
``frames.set_attitude_target_frame``, byte for byte (tests/link/test_odometry_native.py).

``scan_datagram(data, build_odometry)`` frames a whole datagram and checks every frame's
flags and CRC in C, building the ODOMETRY frames with the same builder (``frames.scan``;
tests/link/test_fast_path_connection.py: the same counters, slots and statistics).

The extension is optional (built by ``pip install`` / ``setup.py build_ext`` with a C
compiler) and guarded by an API number. ``REPC_LINK_KERNELS=python`` (or ``numpy``) in the
environment forces the Python builder; it is read at import and by :func:`select`.
"""

from __future__ import annotations

import math
import struct
import types
from collections.abc import Callable

import numpy as np

from repc_companion.native import (
    FALLBACK_IMPLS,
    OptionalKernel,
    choose_compiled,
    describe_choice,
    fallback_reason,
)

from . import codec, covariance
from ._mav import mavlink

API = 6  # the argument lists called here (ODOMETRY_API in _odometry.c)
ENV_VAR = "REPC_LINK_KERNELS"
IMPLS = FALLBACK_IMPLS

_KERNEL = OptionalKernel("repc_companion.link._odometry", ENV_VAR,
                         "compiled ODOMETRY builder", api=API)
#: The extension module (None when not built or stale).
compiled = _KERNEL.compiled
UNAVAILABLE_REASON = _KERNEL.unavailable_reason

#: The field names of codec.Odometry in the order the C builder fills them.
_FIELDS = ("time_usec", "frame_id", "child_frame_id", "pos_ned_m", "q_wxyz", "vel_ned_m_s",
           "rates_frd_rad_s", "pose_cov", "pose_cov_info", "vel_cov", "vel_cov_info",
           "reset_counter", "quality_pct", "estimator_type", "src_system", "src_component")
_INFOS = (covariance.UNKNOWN_FIRST_NAN, covariance.NON_FINITE_DIAGONAL,
          covariance.NEGATIVE_DIAGONAL, covariance.KNOWN_FULL, covariance.KNOWN_PARTIAL)
_WIRE = ("<Qfff4fffffff21f21fBBBBb", 233)
_SAT_WIRE = ("<I4fffffBBB", 39)
_FRAMES = {"MAV_FRAME_GLOBAL": 0, "MAV_FRAME_LOCAL_NED": 1, "MAV_FRAME_BODY_NED": 8,
           "MAV_FRAME_BODY_FRD": 12, "MAV_FRAME_LOCAL_FRD": 20}


def _layout_problem(module) -> str:
    """Empty when what ``module`` hard-codes (wire layout, frame numbers, the Odometry class
    it fills slot by slot) is what this Python has; else why not."""
    cls = mavlink.MAVLink_odometry_message
    if ((cls.unpacker.format, cls.unpacker.size) != _WIRE or module.PAYLOAD_LEN != _WIRE[1]
            or cls.id != module.MSG_ID):
        return f"ODOMETRY wire layout {cls.unpacker.format!r} is not the compiled one"
    sat = mavlink.MAVLink_set_attitude_target_message
    if ((sat.unpacker.format, sat.unpacker.size) != _SAT_WIRE or sat.id != module.SAT_ID
            or sat.unpacker.size != module.SAT_LEN):
        return f"SET_ATTITUDE_TARGET wire layout {sat.unpacker.format!r} is not the compiled one"
    if any(getattr(mavlink, name) != v for name, v in _FRAMES.items()):
        return "MAV_FRAME numbers are not the compiled ones"
    if not module.HOST_LITTLE_ENDIAN:
        return "big-endian host"
    odo = codec.Odometry
    if (odo.__slots__ != _FIELDS or odo.__new__ is not object.__new__
            or hasattr(odo, "__post_init__")
            or not all(type(vars(odo)[f]) is types.MemberDescriptorType for f in _FIELDS)):
        return "codec.Odometry is not the slots dataclass the compiled builder fills"
    if struct.pack("<d", codec._NAN_QUAT[0]) != struct.pack("<d", math.nan):
        return "codec's unknown-attitude NaN is not math.nan"
    return ""


if compiled is not None:
    UNAVAILABLE_REASON = _layout_problem(compiled)
    if UNAVAILABLE_REASON:
        compiled = None
    else:
        compiled.configure(codec.Odometry, _FIELDS, np.frombuffer, _INFOS, math.nan,
                           mavlink.MAVLink_set_attitude_target_message.crc_extra)

#: The compiled builder ``fast(datagram, start) -> Odometry | None`` that
#: :func:`frames.decode_frame` calls for an ODOMETRY frame (None: the Python builder runs).
fast: Callable[[bytes, int], codec.Odometry | None] | None = None
#: ``attitude_target_frame(q, thrust_norm, type_mask, seq, src_system, src_component,
#: time_boot_ms, target_system, target_component) -> bytes | None``: the unsigned
#: SET_ATTITUDE_TARGET frame ``codec.attitude_target_values`` + ``frames.set_attitude_target_frame``
#: give, in one call (None: the Python packs, and raises what it raises).
attitude_target_frame: Callable[..., bytes | None] | None = None


def why_not_compiled() -> str:
    """Empty when ``auto`` runs the compiled module, else the reason (one phrase)."""
    return fallback_reason(compiled, UNAVAILABLE_REASON, ENV_VAR)


def select(impl: str = "auto") -> str:
    """Choose the builder of the fast path (sets :data:`fast`); returns ``"c"`` or
    ``"python"``. ``auto``: compiled when built and not disabled by :data:`ENV_VAR`; ``c``
    raises ValueError when it cannot run (tests and benchmarks that must measure it)."""
    global fast, attitude_target_frame
    on = choose_compiled(impl, why_not_compiled)
    fast = compiled.odometry if on else None
    attitude_target_frame = compiled.attitude_target_frame if on else None
    return "c" if on else "python"


def describe() -> str:
    """One phrase for benchmarks: which builder the fast path runs now."""
    return describe_choice(fast is not None, why_not_compiled)


select()
