"""MAVLink frames of UDP datagrams; the hot messages without pymavlink objects (pure).

Receiving. A UDP datagram holds whole frames (PX4 and the bundled plant pack several into one),
so it is framed on its own, never glued to the next one. :func:`split_frames` cuts it into
MAVLink 2 frames (magic 0xFD), MAVLink 1 frames (0xFE), runs of other bytes (garbage: what
pymavlink reports as one "Bad prefix") and a truncated tail. :func:`decode_frame` takes a
MAVLink 2 frame of a hot message (:data:`HOT_MESSAGE_IDS`), checks its incompat flags and its
CRC-16/MCRF4XX (with the dialect's CRC_EXTRA), zero-extends a payload truncated by the sender
(MAVLink 2 trailing-zero truncation), unpacks it with the dialect's precompiled
``struct.Struct`` and builds the codec dataclass with the same builder the pymavlink decoders
of :mod:`repc_companion.link.codec` call (ODOMETRY: the compiled builder of
:mod:`repc_companion.link.odometry_native` first, bit-identical, when built). Every other
frame is pymavlink's (the connection hands it over). Signatures are not verified here: a signed
frame is taken as pymavlink takes it without a key, so the connection uses this path only with
signing off.

Sending. :func:`frame_v2` builds a MAVLink 2 frame byte for byte as pymavlink's
``MAVLink_message._pack`` does (trailing zeros stripped down to one byte, incompat flag SIGNED
when signing, CRC, signature = link id, 48-bit timestamp and the first 6 bytes of
SHA-256(key + frame)); :func:`set_attitude_target_frame` is SET_ATTITUDE_TARGET (82) on it.

The dialect tables (CRC_EXTRA, payload sizes, wire order of the fields) are read from
pymavlink's message classes once, at import.
"""

from __future__ import annotations

import hashlib
import operator
import struct
from collections.abc import Callable

from . import codec
from . import odometry_native as _odometry_native
from ._mav import mavlink

try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is a dependency; pymavlink's pure fallback
    def _mcrf4xx(data: bytes) -> int:
        return mavlink.x25crc(data).crc

MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2  # 0xFD
MAGIC_V1 = mavlink.PROTOCOL_MARKER_V1  # 0xFE
HEADER_LEN_V2 = mavlink.HEADER_LEN_V2  # 10
HEADER_LEN_V1 = mavlink.HEADER_LEN_V1  # 6
CRC_LEN = 2
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13
IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED  # 1

# split_frames kinds
V2, V1, GARBAGE, TRUNCATED = range(4)
# decode_frame statuses
DECODED, NOT_HOT, BAD_CRC, BAD_FLAGS, DEFERRED = range(5)
# a scanned frame (link._odometry.scan_datagram): hot, flags and CRC good (decode_checked)
CHECKED = 5

_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_LINK_TIMESTAMP = struct.Struct("<BQ")


def _next_magic(data: bytes, start: int) -> int:
    """Index of the first 0xFD or 0xFE at or after ``start`` (``len(data)`` if none)."""
    n = len(data)
    a = data.find(b"\xfd", start)
    b = data.find(b"\xfe", start, n if a < 0 else a)
    if b >= 0:
        return b
    return n if a < 0 else a


def split_frames(data: bytes) -> list[tuple[int, int, int]]:
    """Cut one datagram into ``(kind, start, end)`` chunks covering it in order.

    ``kind`` is :data:`V2` / :data:`V1` (a complete frame, signature block included),
    :data:`GARBAGE` (bytes up to the next magic byte) or :data:`TRUNCATED` (a frame cut short
    by the end of the datagram; always last). Frame lengths come from the length byte (and the
    SIGNED incompat flag of a MAVLink 2 frame), as in pymavlink's parser.
    """
    out = []
    n = len(data)
    i = 0
    while i < n:
        magic = data[i]
        if magic == MAGIC_V2 or magic == MAGIC_V1:
            if n - i < 3:
                out.append((TRUNCATED, i, n))
                break
            if magic == MAGIC_V2:
                kind = V2
                end = i + HEADER_LEN_V2 + CRC_LEN + data[i + 1]
                if data[i + 2] & IFLAG_SIGNED:
                    end += SIGNATURE_LEN
            else:
                kind = V1
                end = i + HEADER_LEN_V1 + CRC_LEN + data[i + 1]
            if end > n:
                out.append((TRUNCATED, i, n))
                break
            out.append((kind, i, end))
            i = end
        else:
            j = _next_magic(data, i + 1)
            out.append((GARBAGE, i, j))
            i = j
    return out


def msg_id_v2(data: bytes, start: int) -> int:
    """Message id of the MAVLink 2 frame at ``data[start]`` (24 bits, little endian)."""
    return data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16


def message_name(data: bytes, start: int) -> str:
    """The dialect's name of the MAVLink 2 frame's message (``UNKNOWN_<id>`` if none)."""
    msg_id = msg_id_v2(data, start)
    cls = mavlink.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else f"UNKNOWN_{msg_id}"


# --------------------------------------------------------------------------- hot messages


def wire_index(cls) -> dict[str, int | slice]:
    """Where each field of the pymavlink message class ``cls`` is in its unpacked wire tuple:
    an index for a scalar, a slice for an array (a char array is one ``bytes`` item, with its
    trailing NULs: pymavlink strips them).

    Raises
    ------
    ValueError
        The field lengths do not add up to the items of ``cls``'s unpacker.
    """
    out: dict[str, int | slice] = {}
    k = 0
    for name, length in zip(cls.ordered_fieldnames, cls.lengths, strict=True):
        out[name] = k if length == 1 else slice(k, k + length)
        k += length
    if k != len(cls.unpacker.unpack(bytes(cls.unpacker.size))):
        raise ValueError(f"{cls.msgname}: field lengths do not match its unpacker")
    return out


def field_getter(cls, *fields) -> Callable[[tuple], tuple]:
    """``itemgetter`` of ``fields`` out of ``cls``'s unpacked wire tuple.

    A field is a name (a scalar gives its value, an array its slice) or a tuple of names of
    scalars adjacent on the wire (their slice, e.g. ``("x", "y", "z")``). At least two fields
    (so that the getter returns a tuple).
    """
    if len(fields) < 2:
        raise ValueError("field_getter needs at least two fields")
    index = wire_index(cls)
    keys = []
    for f in fields:
        if isinstance(f, str):
            keys.append(index[f])
            continue
        pos = [index[name] for name in f]
        if not all(type(p) is int for p in pos) or pos != list(range(pos[0], pos[0] + len(f))):
            raise ValueError(f"{cls.msgname}: {f} are not adjacent scalars on the wire")
        keys.append(slice(pos[0], pos[-1] + 1))
    return operator.itemgetter(*keys)


def _hot(cls, value_cls: type, build: Callable, *fields) -> tuple[int, tuple]:
    """(message id, spec): spec = (CRC_EXTRA byte, payload size, unpacker, field getter,
    builder, the codec class it builds). The builder takes the getter's values, then the
    source system and component."""
    return cls.id, (bytes([cls.crc_extra]), cls.unpacker.size, cls.unpacker,
                    field_getter(cls, *fields), build, value_cls)


_XYZ, _VXYZ = ("x", "y", "z"), ("vx", "vy", "vz")
_RATES = ("rollspeed", "pitchspeed", "yawspeed")

_HOT: dict[int, tuple] = dict((
    _hot(mavlink.MAVLink_odometry_message, codec.Odometry, codec.odometry_from_fields,
         "time_usec", "frame_id", "child_frame_id", _XYZ, "q", _VXYZ, _RATES,
         "pose_covariance", "velocity_covariance", "reset_counter", "estimator_type",
         "quality"),
    _hot(mavlink.MAVLink_attitude_quaternion_message, codec.AttitudeQuaternion,
         codec.attitude_quaternion_from_fields,
         "time_boot_ms", ("q1", "q2", "q3", "q4"), _RATES),
    _hot(mavlink.MAVLink_local_position_ned_message, codec.LocalPositionNed,
         codec.local_position_ned_from_fields,
         "time_boot_ms", _XYZ, _VXYZ),
    _hot(mavlink.MAVLink_local_position_ned_cov_message, codec.LocalPositionNedCov,
         codec.local_position_ned_cov_from_fields,
         "time_usec", "estimator_type", _XYZ, _VXYZ, ("ax", "ay", "az"), "covariance"),
    _hot(mavlink.MAVLink_ekf_status_report_message, codec.EkfStatusReport,
         codec.ekf_status_from_fields,
         "flags", "velocity_variance", "pos_horiz_variance", "pos_vert_variance",
         "compass_variance", "terrain_alt_variance", "airspeed_variance"),
    _hot(mavlink.MAVLink_heartbeat_message, codec.Heartbeat, codec.heartbeat_from_fields,
         "type", "autopilot", "base_mode", "custom_mode", "system_status", "mavlink_version"),
    _hot(mavlink.MAVLink_vision_position_estimate_message, codec.VisionPositionEstimate,
         codec.vision_position_from_fields,
         "usec", _XYZ, ("roll", "pitch", "yaw"), "covariance", "reset_counter"),
    _hot(mavlink.MAVLink_vision_speed_estimate_message, codec.VisionSpeedEstimate,
         codec.vision_speed_from_fields, "usec", _XYZ, "covariance", "reset_counter"),
))

_ODOMETRY_ID = mavlink.MAVLink_odometry_message.id

#: Message ids :func:`decode_frame` decodes itself.
HOT_MESSAGE_IDS = frozenset(_HOT)


def _compiled_scan():
    """``scan(data, build_odometry)`` of the compiled builder (``link._odometry``): the chunks
    of :func:`split_frames` as (kind, start, end, status, value), a MAVLink 2 frame with
    :func:`decode_frame`'s check (NOT_HOT, BAD_FLAGS, BAD_CRC; CHECKED when they pass, DECODED
    with the Odometry it built), None for the other kinds; or None when not built."""
    mod = _odometry_native.compiled
    if mod is None or (V2, V1, GARBAGE, TRUNCATED) != (0, 1, 2, 3) or \
            (DECODED, NOT_HOT, BAD_CRC, BAD_FLAGS, CHECKED) != (0, 1, 2, 3, mod.STATUS_CHECKED):
        return None
    mod.set_hot(tuple((mid, spec[0][0]) for mid, spec in _HOT.items()))
    return mod.scan_datagram


_SCAN = _compiled_scan()


def scan():
    """The compiled datagram scan while the compiled builder is selected
    (``odometry_native.select``), else None (:func:`split_frames` and :func:`decode_frame`)."""
    return _SCAN if _odometry_native.fast is not None else None
#: The codec class of each hot message id.
HOT_CLASSES: dict[int, type] = {mid: spec[5] for mid, spec in _HOT.items()}


def hot_ids(classes) -> frozenset[int]:
    """The hot message ids whose codec class is one of ``classes``."""
    classes = set(classes)
    return frozenset(mid for mid, cls in HOT_CLASSES.items() if cls in classes)


def decode_frame(data: bytes, start: int, defer: frozenset[int] = frozenset()
                 ) -> tuple[int, object]:
    """Decode the MAVLink 2 frame at ``data[start]`` (a :data:`V2` chunk of
    :func:`split_frames`) when it is a hot message.

    ``defer``: hot message ids whose dataclass is built later (the expensive part): their
    frame is checked (flags, CRC) now, and :data:`DEFERRED` hands back the builder and its
    arguments (unpacking and building).

    Returns
    -------
    status : int
        :data:`DECODED`, :data:`DEFERRED`, :data:`NOT_HOT` (another message id: pymavlink's),
        :data:`BAD_CRC` or :data:`BAD_FLAGS` (an incompat flag other than SIGNED).
    value : codec dataclass, (builder, arguments tuple) or None
        The message (source ids from the header) when DECODED; ``builder(*arguments)`` is
        it when DEFERRED (and may raise as DECODED's building does).

    Raises
    ------
    codec.DecodeError
        A hot message whose content cannot be represented (e.g. an unsupported frame).
    """
    mid = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
    spec = _HOT.get(mid)
    if spec is None:
        return NOT_HOT, None
    if data[start + 2] & ~IFLAG_SIGNED:
        return BAD_FLAGS, None
    crc_extra = spec[0]
    mlen = data[start + 1]
    stop = start + HEADER_LEN_V2 + mlen
    if _mcrf4xx(data[start + 1:stop] + crc_extra) != data[stop] | data[stop + 1] << 8:
        return BAD_CRC, None
    if mid == _ODOMETRY_ID and mid not in defer:  # the compiled builder when it covers it
        fast = _odometry_native.fast
        if fast is not None:
            value = fast(data, start)
            if value is not None:
                return DECODED, value
    return _unpack(data, start, mid, spec, defer)


def decode_checked(data: bytes, start: int, defer: frozenset[int] = frozenset()
                   ) -> tuple[int, object]:
    """:func:`decode_frame` for a hot MAVLink 2 frame whose flags and CRC were checked
    (``CHECKED`` by :data:`scan`, which also tried the compiled ODOMETRY builder): DECODED or
    DEFERRED, raising what decode_frame raises."""
    mid = data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16
    return _unpack(data, start, mid, _HOT[mid], defer)


def _unpack(data: bytes, start: int, mid: int, spec: tuple, defer: frozenset[int]):
    if mid in defer:
        return DEFERRED, (_build, (data, start, spec))
    return DECODED, _build(data, start, spec)


def _build(data: bytes, start: int, spec: tuple):
    """The codec value of a checked hot frame at ``data[start]`` (payload zero-extended)."""
    _crc_extra, size, unpacker, get, build, _cls = spec
    mlen = data[start + 1]
    if mlen >= size:
        t = unpacker.unpack_from(data, start + HEADER_LEN_V2)
    else:  # trailing zeros were stripped by the sender
        t = unpacker.unpack(data[start + HEADER_LEN_V2:start + HEADER_LEN_V2 + mlen]
                            + bytes(size - mlen))
    return build(*get(t), data[start + 5], data[start + 6])


# --------------------------------------------------------------------------- sending


def frame_v2(msg_id: int, crc_extra: bytes, payload: bytes, seq: int, src_system: int,
             src_component: int, signature: tuple[bytes, int, int] | None = None) -> bytes:
    """One MAVLink 2 frame, byte for byte as pymavlink packs it.

    Parameters
    ----------
    msg_id : int
    crc_extra : bytes (1,)
        The message's CRC_EXTRA.
    payload : bytes
        The full payload in wire order (trailing zeros are stripped here, down to one byte).
    seq, src_system, src_component : int
        Header fields (the sender's sequence number and ids).
    signature : (secret_key (32,), link_id, timestamp) or None
        Sign the frame (incompat flag SIGNED; the caller advances its timestamp by one).
    """
    body = payload.rstrip(b"\x00") or payload[:1]
    frame = _HEADER_V2.pack(MAGIC_V2, len(body), 0 if signature is None else IFLAG_SIGNED, 0,
                            seq, src_system, src_component, msg_id & 0xFFFF, msg_id >> 16) + body
    frame += _CRC.pack(_mcrf4xx(frame[1:] + crc_extra))
    if signature is None:
        return frame
    key, link_id, timestamp = signature
    frame += _LINK_TIMESTAMP.pack(link_id, timestamp)[:7]
    return frame + hashlib.sha256(key + frame).digest()[:6]


_SET_ATTITUDE_TARGET = mavlink.MAVLink_set_attitude_target_message
_SAT_ID = _SET_ATTITUDE_TARGET.id
_SAT_CRC_EXTRA = bytes([_SET_ATTITUDE_TARGET.crc_extra])
_SAT_PAYLOAD = _SET_ATTITUDE_TARGET.unpacker  # "<I4fffffBBB": the order below
_SAT_LEN = _SAT_PAYLOAD.size
# header and payload in one go, for the usual frame (type_mask, the last byte, is not zero:
# nothing to strip; unsigned)
_SAT_FRAME = struct.Struct(_HEADER_V2.format + _SAT_PAYLOAD.format.lstrip("<"))
if _SET_ATTITUDE_TARGET.ordered_fieldnames != [
        "time_boot_ms", "q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust",
        "target_system", "target_component", "type_mask"]:  # pragma: no cover
    raise ImportError("pymavlink's SET_ATTITUDE_TARGET wire layout is not the one packed here")


def set_attitude_target_frame(seq: int, src_system: int, src_component: int,
                              time_boot_ms: int, target_system: int, target_component: int,
                              type_mask: int, q_wxyz, body_rates_frd_rad_s, thrust_norm: float,
                              signature: tuple[bytes, int, int] | None = None) -> bytes:
    """SET_ATTITUDE_TARGET (82) frame of checked values (see
    ``codec.attitude_target_values``): ``q_wxyz`` (4,), ``body_rates_frd_rad_s`` (3,).

    Raises
    ------
    struct.error
        A value out of its wire type's range (e.g. ``type_mask`` > 255), as pymavlink does.
    """
    w, x, y, z = q_wxyz
    p, q, r = body_rates_frd_rad_s
    if signature is None and type_mask:
        frame = _SAT_FRAME.pack(MAGIC_V2, _SAT_LEN, 0, 0, seq, src_system, src_component,
                                _SAT_ID, 0, time_boot_ms, w, x, y, z, p, q, r, thrust_norm,
                                target_system, target_component, type_mask)
        return frame + _CRC.pack(_mcrf4xx(frame[1:] + _SAT_CRC_EXTRA))
    payload = _SAT_PAYLOAD.pack(time_boot_ms, w, x, y, z, p, q, r, thrust_norm, target_system,
                                target_component, type_mask)
    return frame_v2(_SAT_ID, _SAT_CRC_EXTRA, payload, seq, src_system, src_component,
                    signature)
