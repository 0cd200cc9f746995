"""Link workloads for ``python -m repc_companion.bench.link`` (pymavlink stays in ``link/``).

A PX4-like state datagram (ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ODOMETRY packed into
one datagram, ODOMETRY last, as PX4 and the bundled plant send them) and the two ways of
reading it and of packing a setpoint: through pymavlink objects (what the connection did
before the fast path, and still does for TCP, serial and signed links) and through
:mod:`repc_companion.link.frames`.
"""

from __future__ import annotations

import math

import numpy as np

from . import codec, frames
from ._mav import mavlink

#: ODOMETRY variants: "px4" = velocity in BODY_FRD, diagonal-only covariances (NaN elsewhere);
#: "plant" = the bundled plant's (velocity in LOCAL_NED, position block with cross terms).
ODOMETRY_STYLES = ("px4", "plant")

_Q = (0.9961946980917455, 0.0, 0.0, 0.08715574274765817)  # 10 deg yaw


def _odometry_triangles(style: str) -> list[float]:
    iu = np.triu_indices(6)
    if style == "px4":
        cov = np.full((6, 6), math.nan)
        np.fill_diagonal(cov, [0.01, 0.01, 0.02, 1e-4, 1e-4, 4e-4])
    else:
        a = np.array([[0.1, 0.02, 0.0], [0.02, 0.1, 0.01], [0.0, 0.01, 0.15]])
        cov = np.zeros((6, 6))
        cov[:3, :3] = a @ a.T
        cov[3, 3] = cov[4, 4] = cov[5, 5] = 1e-4
    return cov[iu].tolist()


def state_datagram(style: str = "px4", seq: int = 0) -> bytes:
    """ATTITUDE_QUATERNION + LOCAL_POSITION_NED + ODOMETRY from system 1, component 1, as one
    datagram (sequence numbers ``seq`` .. ``seq + 2``)."""
    if style not in ODOMETRY_STYLES:
        raise ValueError(f"odometry style must be one of {ODOMETRY_STYLES}, got {style!r}")
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.seq = seq % 256
    tri = _odometry_triangles(style)
    child = mavlink.MAV_FRAME_BODY_FRD if style == "px4" else mavlink.MAV_FRAME_LOCAL_NED
    msgs = (
        mavlink.MAVLink_attitude_quaternion_message(123456, *_Q, 0.01, -0.02, 0.03, [0.0] * 4),
        mavlink.MAVLink_local_position_ned_message(123456, 1.0, 2.0, -3.0, 0.1, 0.2, -0.05),
        mavlink.MAVLink_odometry_message(
            123456000, mavlink.MAV_FRAME_LOCAL_NED, child, 1.0, 2.0, -3.0, list(_Q),
            0.1, 0.2, -0.05, 0.01, -0.02, 0.03, tri, tri, 0, mavlink.MAV_ESTIMATOR_TYPE_VIO,
            90),
    )
    out = b""
    for m in msgs:
        out += m.pack(tx)
        tx.seq = (tx.seq + 1) % 256
    return out


def pymavlink_parser():
    """A pymavlink receiver as the connection's file has it (robust parsing)."""
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    return rx


def read_pymavlink(rx, datagram: bytes) -> list:
    """The old read: pymavlink parses every frame, ``codec.decode`` each message."""
    return [codec.decode(m) for m in rx.parse_buffer(datagram) or ()]


def read_frames(datagram: bytes) -> list:
    """The fast read: :func:`frames.split_frames` + :func:`frames.decode_frame`."""
    return [frames.decode_frame(datagram, a)[1]
            for kind, a, _b in frames.split_frames(datagram) if kind == frames.V2]


def setpoint_sender(src_system: int = 1, src_component: int = codec.COMPANION_COMPONENT_ID):
    """A pymavlink MAVLink object that packs our setpoints (sequence, ids)."""
    return mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)


def pack_pymavlink(mav, q_wxyz, thrust_norm: float, time_boot_ms: int,
                   type_mask: int = codec.DEFAULT_ATTITUDE_TYPE_MASK) -> bytes:
    """The old pack: ``codec.encode_set_attitude_target`` + pymavlink's ``msg.pack``."""
    buf = codec.encode_set_attitude_target(q_wxyz, thrust_norm, 1, 1, type_mask,
                                           time_boot_ms).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def pack_frames(mav, q_wxyz, thrust_norm: float, time_boot_ms: int,
                type_mask: int = codec.DEFAULT_ATTITUDE_TYPE_MASK) -> bytes:
    """The fast pack: ``codec.attitude_target_values`` + ``frames.set_attitude_target_frame``."""
    q, rates, thrust = codec.attitude_target_values(q_wxyz, thrust_norm, type_mask)
    buf = frames.set_attitude_target_frame(mav.seq, mav.srcSystem, mav.srcComponent,
                                           time_boot_ms, 1, 1, type_mask, q, rates, thrust)
    mav.seq = (mav.seq + 1) % 256
    return buf
