"""link.frames against pymavlink: packed SET_ATTITUDE_TARGET frames byte for byte, decoded hot
messages field for field (the pymavlink path: parse + codec.decode), datagram framing."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link import codec, frames
from repc_companion.link._mav import mavlink

NAN = math.nan
KEY = bytes(range(32))

f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)
f32_finite = st.floats(-1e6, 1e6, width=32)
u8 = st.integers(0, 255)


# --------------------------------------------------------------------------- helpers


def assert_same(a, b):
    """Equal field by field: arrays bit for bit (NaN-aware, -0.0 kept), shape, dtype,
    read-only; CovarianceInfo and scalars by ==."""
    assert type(a) is type(b)
    for name in type(a).__slots__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert isinstance(x, np.ndarray) and isinstance(y, np.ndarray), name
            assert x.shape == y.shape and x.dtype == y.dtype == np.float64, name
            assert x.tobytes() == y.tobytes(), (name, x, y)
            assert not x.flags.writeable and not y.flags.writeable, name
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), name
        else:
            assert x == y and type(x) is type(y), (name, x, y)


def packed(msg, src_system=1, src_component=1, seq=0, signing_key=None, force_mavlink1=False):
    tx = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    tx.seq = seq
    if signing_key is not None:
        tx.signing.secret_key = signing_key
        tx.signing.sign_outgoing = True
        tx.signing.link_id = 3
        tx.signing.timestamp = 123456789
    return msg.pack(tx, force_mavlink1=force_mavlink1)


def pymavlink_path(buf):
    """What the connection did before: pymavlink parses, codec.decode (or the error)."""
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    msgs = rx.parse_buffer(buf)
    assert msgs is not None and len(msgs) == 1, msgs
    msg = msgs[0]
    if msg.get_type() == "BAD_DATA":
        return "bad", None
    try:
        return "ok", codec.decode(msg)
    except codec.DecodeError as e:
        return "error", str(e)


def fast_path(buf):
    chunks = frames.split_frames(buf)
    assert chunks == [(frames.V2, 0, len(buf))], chunks
    try:
        status, value = frames.decode_frame(buf, 0)
    except codec.DecodeError as e:
        return "error", str(e)
    if status == frames.DECODED:
        return "ok", value
    assert status != frames.NOT_HOT
    return "bad", None


def same_both_paths(msg, **kw):
    buf = packed(msg, **kw)
    ref, got = pymavlink_path(buf), fast_path(buf)
    assert ref[0] == got[0], (ref, got)
    if ref[0] == "ok":
        assert_same(ref[1], got[1])
    else:
        assert ref[1] == got[1]
    return buf, got


# --------------------------------------------------------------------------- covariances

def _triangle(kind, values, n=6):
    iu = np.triu_indices(n)
    if kind == "unknown":
        return [NAN] * len(iu[0])
    if kind == "diag_nan":  # PX4
        c = np.full((n, n), NAN)
        np.fill_diagonal(c, np.abs(values[:n]))
        return c[iu].tolist()
    if kind == "diag_zero":
        return np.diag(np.abs(values[:n]))[iu].tolist()
    a = np.asarray(values[:n * n], dtype=float).reshape(n, n)
    if kind == "psd":
        c = a @ a.T * 1e-3
    elif kind == "indefinite":
        c = (a + a.T) * 0.1
    elif kind == "nan_diag":
        c = a @ a.T
        c[1, 1] = NAN
    elif kind == "negative_diag":
        c = a @ a.T
        c[2, 2] = -1.0
    else:  # "partial": some off-diagonals NaN, some inf
        c = a @ a.T * 1e-3
        c[0, 3] = c[3, 0] = NAN
        c[1, 2] = c[2, 1] = math.inf
    return c[iu].tolist()


COV_KINDS = ["unknown", "diag_nan", "diag_zero", "psd", "indefinite", "nan_diag",
             "negative_diag", "partial"]
covs = st.tuples(st.sampled_from(COV_KINDS),
                 st.lists(st.floats(-3, 3), min_size=81, max_size=81))


# --------------------------------------------------------------------------- decoding


@settings(max_examples=300, deadline=None, derandomize=True)
@given(t_us=st.integers(0, 2**64 - 1),
       frame_id=st.sampled_from([1, 20, 1, 21, 0, 16, 17, 14, 18]),
       child=st.sampled_from([12, 1, 20, 8, 0, 12, 21, 7, 16, 15]),
       pos=st.lists(f32, min_size=3, max_size=3),
       q=st.one_of(st.lists(f32_finite, min_size=4, max_size=4),
                   st.just([0.0] * 4), st.just([NAN] * 4),
                   st.lists(f32, min_size=4, max_size=4)),
       vel=st.lists(f32, min_size=3, max_size=3),
       rates=st.lists(f32, min_size=3, max_size=3),
       pose=covs, velc=covs, reset=u8, est=u8, quality=st.integers(-128, 127),
       src=st.tuples(st.integers(1, 255), st.integers(0, 255)), seq=u8)
def test_odometry_fast_path_equals_pymavlink_path(t_us, frame_id, child, pos, q, vel, rates,
                                                   pose, velc, reset, est, quality, src, seq):
    msg = mavlink.MAVLink_odometry_message(
        t_us, frame_id, child, *pos, q, *vel, *rates, _triangle(*pose), _triangle(*velc),
        reset, est, quality)
    same_both_paths(msg, src_system=src[0], src_component=src[1], seq=seq)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(t_ms=st.integers(0, 2**32 - 1), vals=st.lists(f32, min_size=11, max_size=11),
       src=st.tuples(st.integers(1, 255), st.integers(0, 255)))
def test_attitude_quaternion_and_local_position_equal_pymavlink_path(t_ms, vals, src):
    for msg in (mavlink.MAVLink_attitude_quaternion_message(t_ms, *vals[:7], vals[7:11]),
                mavlink.MAVLink_local_position_ned_message(t_ms, *vals[:6])):
        same_both_paths(msg, src_system=src[0], src_component=src[1])


@settings(max_examples=100, deadline=None, derandomize=True)
@given(t_us=st.integers(0, 2**64 - 1), est=u8, vals=st.lists(f32, min_size=9, max_size=9),
       kind=st.sampled_from(COV_KINDS), raw=st.lists(st.floats(-3, 3), min_size=81,
                                                       max_size=81),
       flags=st.integers(0, 65535), ekf=st.lists(f32, min_size=6, max_size=6))
def test_local_position_cov_and_ekf_status_equal_pymavlink_path(t_us, est, vals, kind, raw,
                                                                 flags, ekf):
    same_both_paths(mavlink.MAVLink_local_position_ned_cov_message(
        t_us, est, *vals, _triangle(kind, raw, n=9)))
    same_both_paths(mavlink.MAVLink_ekf_status_report_message(flags, *ekf))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(t_us=st.integers(0, 2**64 - 1), vals=st.lists(f32, min_size=6, max_size=6),
       pose=covs, kind3=st.sampled_from(COV_KINDS[:-1]), raw=st.lists(st.floats(-3, 3),
                                                                  min_size=81, max_size=81),
       reset=u8, src=st.tuples(st.integers(1, 255), st.integers(0, 255)))
def test_vision_position_and_speed_equal_pymavlink_path(t_us, vals, pose, kind3, raw, reset,
                                                        src):
    tri3 = _triangle(kind3, raw, n=3)       # (0,0) (0,1) (0,2) (1,1) (1,2) (2,2)
    rows = [tri3[0], tri3[1], tri3[2], tri3[1], tri3[3], tri3[4], tri3[2], tri3[4], tri3[5]]
    _b, (_s, vp) = same_both_paths(mavlink.MAVLink_vision_position_estimate_message(
        t_us, *vals, _triangle(*pose), reset), src_system=src[0], src_component=src[1])
    _b, (_s, vs) = same_both_paths(mavlink.MAVLink_vision_speed_estimate_message(
        t_us, *vals[:3], rows, reset), src_system=src[0], src_component=src[1])
    assert vp.reset_counter == vs.reset_counter == reset and vp.usec == vs.usec == t_us
    assert (vs.vel_cov is None) == (not vs.vel_cov_info.known)
    assert vs.vel_cov is not None or kind3 in ("unknown", "nan_diag", "negative_diag",
                                              "indefinite")
    if vs.vel_cov is not None:
        np.testing.assert_array_equal(vs.vel_cov, vs.vel_cov.T)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(typ=u8, autopilot=u8, base=u8, custom=st.integers(0, 2**32 - 1), status=u8,
       version=u8, src=st.tuples(st.integers(1, 255), st.integers(0, 255)))
def test_heartbeat_equals_pymavlink_path(typ, autopilot, base, custom, status, version, src):
    same_both_paths(mavlink.MAVLink_heartbeat_message(typ, autopilot, base, custom, status,
                                                      version),
                    src_system=src[0], src_component=src[1])


@pytest.mark.parametrize("autopilot", [mavlink.MAV_AUTOPILOT_PX4,
                                       mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0])
def test_heartbeat_modes(autopilot):
    _buf, (_, hb) = same_both_paths(mavlink.MAVLink_heartbeat_message(
        2, autopilot, 129, (4 << 16) | (3 << 24), 4, 3))
    assert hb.armed


def test_truncated_payloads_are_zero_extended():
    """pymavlink strips trailing zeros (MAVLink 2): these frames are shorter than the
    message; the missing fields are zero on both paths."""
    cases = [
        mavlink.MAVLink_odometry_message(  # quality, estimator, reset, child... zero
            5, 1, 0, 1, 2, 3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0),
        mavlink.MAVLink_odometry_message(  # everything after time/frame zero: short frame
            0, 1, 0, 0, 0, 0, [0, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0),
        mavlink.MAVLink_attitude_quaternion_message(7, 1, 0, 0, 0, 0, 0, 0, [0] * 4),
        mavlink.MAVLink_local_position_ned_message(9, 1, 0, 0, 0, 0, 0),
        mavlink.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, 0, 0),  # 1 byte left
        mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_ekf_status_report_message(0, 0.5, 0, 0, 0, 0, 0),
        # a sender without the MAVLink 2 extensions (covariance, reset_counter): zeros
        mavlink.MAVLink_vision_position_estimate_message(3, 1, 2, 3, 0, 0, 0, [0.0] * 21, 0),
        mavlink.MAVLink_vision_speed_estimate_message(3, 1, 2, 3, [0.0] * 9, 0),
    ]
    for msg in cases:
        buf, (status, _value) = same_both_paths(msg)
        assert buf[1] < msg.unpacker.size, (msg, buf[1])
        assert status in ("ok", "error")


def test_longer_payload_than_the_dialect_is_cut_as_pymavlink_cuts_it():
    """A newer dialect's extension fields: pymavlink decodes the known prefix."""
    msg = mavlink.MAVLink_local_position_ned_message(9, 1, 2, 3, 4, 5, 6)
    payload = msg.unpacker.pack(9, 1, 2, 3, 4, 5, 6) + b"\x07\x08"
    buf = frames.frame_v2(msg.id, bytes([msg.crc_extra]), payload, 0, 1, 1)
    ref, got = pymavlink_path(buf), fast_path(buf)
    assert ref[0] == got[0] == "ok"
    assert_same(ref[1], got[1])


def test_bad_crc_and_incompat_flags_are_refused_like_pymavlink():
    good = packed(mavlink.MAVLink_local_position_ned_message(9, 1, 2, 3, 4, 5, 6))
    for i in range(1, len(good)):  # every single-byte corruption of header/payload/CRC
        bad = bytearray(good)
        bad[i] ^= 0x5A
        bad = bytes(bad)
        chunks = frames.split_frames(bad)
        if chunks != [(frames.V2, 0, len(bad))]:
            continue  # the length or the flags byte changed the framing
        ref = pymavlink_path(bad)
        try:
            status, _ = frames.decode_frame(bad, 0)
        except codec.DecodeError:
            status = None
        if status == frames.NOT_HOT:  # the id byte changed: pymavlink's frame
            continue
        assert ref[0] == "bad" and status in (frames.BAD_CRC, frames.BAD_FLAGS), (i, status)
    flagged = bytearray(good)
    flagged[2] = 0x02  # an unknown incompat flag, CRC still right for the rest
    assert frames.decode_frame(bytes(flagged), 0)[0] == frames.BAD_FLAGS
    assert pymavlink_path(bytes(flagged))[0] == "bad"


def test_signed_frame_without_a_key_is_taken_as_pymavlink_takes_it():
    msg = mavlink.MAVLink_local_position_ned_message(9, 1, 2, 3, 4, 5, 6)
    buf, (status, value) = same_both_paths(msg, signing_key=KEY)
    assert buf[2] & frames.IFLAG_SIGNED and len(buf) == 12 + buf[1] + 13
    assert status == "ok" and value.time_boot_ms == 9


def test_wire_index_and_field_getter_refuse_what_they_cannot_do():
    assert frames.wire_index(mavlink.MAVLink_param_value_message)["param_id"] == 3  # bytes

    class Broken(mavlink.MAVLink_local_position_ned_message):
        lengths = (1, 1, 1, 1, 1, 1, 2)

    with pytest.raises(ValueError, match="do not match"):
        frames.wire_index(Broken)
    with pytest.raises(ValueError, match="adjacent"):
        frames.field_getter(mavlink.MAVLink_odometry_message, "time_usec", ("x", "vx"))
    with pytest.raises(ValueError, match="two fields"):
        frames.field_getter(mavlink.MAVLink_odometry_message, "time_usec")
    idx = frames.wire_index(mavlink.MAVLink_odometry_message)
    assert idx["time_usec"] == 0 and idx["q"] == slice(4, 8)


def test_hot_message_ids():
    assert frozenset({0, 31, 32, 64, 102, 103, 193, 331}) == frames.HOT_MESSAGE_IDS
    for msg_id in frames.HOT_MESSAGE_IDS:  # every hot type is one codec consumes
        assert mavlink.mavlink_map[msg_id].msgname in codec.CONSUMED_TYPES


# --------------------------------------------------------------------------- framing


def _state(seq0=0):
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tx.seq = seq0
    out = []
    for m in (mavlink.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0, [0] * 4),
              mavlink.MAVLink_system_time_message(11, 22),
              mavlink.MAVLink_local_position_ned_message(1, 1, 2, 3, 4, 5, 6)):
        out.append(m.pack(tx))
        tx.seq += 1
    return out


def test_split_several_frames_v1_garbage_and_truncated_tail():
    a, b, c = _state()
    v1 = packed(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), force_mavlink1=True)
    signed = packed(mavlink.MAVLink_system_time_message(1, 2), signing_key=KEY)
    junk = b"\x00\x01garbage\xff"
    data = junk + a + b + v1 + b"\x33" + signed + c + a[:7]
    chunks = frames.split_frames(data)
    spans = [data[s:e] for _k, s, e in chunks]
    assert [k for k, _s, _e in chunks] == [frames.GARBAGE, frames.V2, frames.V2, frames.V1,
                                           frames.GARBAGE, frames.V2, frames.V2,
                                           frames.TRUNCATED]
    assert spans == [junk, a, b, v1, b"\x33", signed, c, a[:7]]
    assert b"".join(spans) == data
    assert frames.split_frames(b"") == []
    assert frames.split_frames(b"\xfd\x05") == [(frames.TRUNCATED, 0, 2)]
    assert frames.split_frames(b"\xfe") == [(frames.TRUNCATED, 0, 1)]
    assert frames.split_frames(b"ab\xfe") == [(frames.GARBAGE, 0, 2), (frames.TRUNCATED, 2, 3)]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.binary(max_size=400))
def test_split_covers_any_bytes_in_order(data):
    chunks = frames.split_frames(data)
    assert b"".join(data[s:e] for _k, s, e in chunks) == data
    assert all(e > s for _k, s, e in chunks)
    assert all(k != frames.TRUNCATED for k, _s, _e in chunks[:-1])
    for kind, s, _e in chunks:
        if kind == frames.V2:
            try:
                frames.decode_frame(data, s)
            except codec.DecodeError:
                pass


def test_message_name_and_id():
    a, _b, _c = _state()
    assert frames.msg_id_v2(a, 0) == 31 and frames.message_name(a, 0) == "ATTITUDE_QUATERNION"
    unknown = frames.frame_v2(59999, b"\x00", b"\x01", 0, 1, 1)
    assert frames.message_name(unknown, 0) == "UNKNOWN_59999"
    assert frames.decode_frame(unknown, 0) == (frames.NOT_HOT, None)


# --------------------------------------------------------------------------- packing


def _sender(seq=0, src=(1, 191), signing=None):
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.seq = seq
    if signing is not None:
        mav.signing.secret_key, mav.signing.link_id, mav.signing.timestamp = signing
        mav.signing.sign_outgoing = True
    return mav


def _fast(mav, q, thrust, target, mask, t_ms):
    q_unit, rates, th = codec.attitude_target_values(q, thrust, mask)
    sig = mav.signing
    signature = (sig.secret_key, sig.link_id, sig.timestamp) if sig.sign_outgoing else None
    buf = frames.set_attitude_target_frame(mav.seq, mav.srcSystem, mav.srcComponent,
                                           int(t_ms) & 0xFFFFFFFF, target[0], target[1], mask,
                                           q_unit, rates, th, signature)
    if signature is not None:
        sig.timestamp += 1
    return buf


edge_floats = st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e-7, 5e-7, 1e-6, 1e30, -1e30, 3.4e38,
                               1e-45, 0.5, 2.0])
q_values = st.one_of(st.lists(st.floats(-2, 2), min_size=4, max_size=4),
                     st.lists(edge_floats, min_size=4, max_size=4),
                     st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4,
                              max_size=4))
thrusts = st.one_of(st.floats(-1, 2), st.sampled_from([0.0, -0.0, 1.0, -1e-300, 1 + 1e-16,
                                                         NAN, math.inf, -math.inf, 0.5]))
masks = st.one_of(st.sampled_from([0, 1, 7, 7 | 64, 7 | 64 | 128, 128, 255, 32, 39]), u8)


@settings(max_examples=500, deadline=None, derandomize=True)
@given(q=q_values, thrust=thrusts, mask=masks, t_ms=st.integers(0, 2**40), seq=u8,
       target=st.tuples(u8, u8), src=st.tuples(u8, u8), signed=st.booleans(),
       as_array=st.booleans())
def test_packed_setpoint_is_byte_identical_to_pymavlink(q, thrust, mask, t_ms, seq, target,
                                                         src, signed, as_array):
    signing = (KEY, 7, 10**12 + seq) if signed else None
    ref_mav, fast_mav = _sender(seq, src, signing), _sender(seq, src, signing)
    qin = np.array(q) if as_array else q
    try:
        ref = codec.encode_set_attitude_target(qin, thrust, target[0], target[1], mask,
                                               t_ms).pack(ref_mav)
    except ValueError as e:
        with pytest.raises(ValueError) as got:
            _fast(fast_mav, qin, thrust, target, mask, t_ms)
        assert str(got.value) == str(e)
        return
    assert _fast(fast_mav, qin, thrust, target, mask, t_ms) == ref
    assert fast_mav.signing.timestamp == ref_mav.signing.timestamp
    if mask == 0:
        assert len(ref) < 12 + 39 + (13 if signed else 0)  # truncated: both did it


def test_pack_refuses_out_of_range_fields_like_pymavlink():
    mav = _sender()
    with pytest.raises(struct.error):
        codec.encode_set_attitude_target([1, 0, 0, 0], 0.5, 1, 1, 256).pack(mav)
    with pytest.raises(struct.error):
        _fast(mav, [1, 0, 0, 0], 0.5, (1, 1), 256, 0)
    with pytest.raises(struct.error):
        _fast(mav, [1, 0, 0, 0], 0.5, (300, 1), 7, 0)


def _reference_check_q(q_wxyz):
    """The numpy check the encoder had before the plain-float one."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q_wxyz must be 4 finite floats, got {q_wxyz!r}")
    with np.errstate(over="ignore"):
        norm = math.sqrt(float(q @ q))
    if norm < 1e-6:
        raise ValueError("q_wxyz has zero norm")
    return (q / norm).tolist()


@pytest.mark.parametrize("q", [
    [1, 0, 0, 0], (0.5, 0.5, 0.5, 0.5), np.array([0.1, 0.2, 0.3, 0.4], dtype=np.float32),
    np.array([1, 2, 3, 4]), [np.float64(1.0), 0, 0, 0], [True, False, False, False],
    ["1", "0", "0", "0"], [1e-7, 0, 0, 0], [1e-6, 0, 0, 0], [1e200, 1e200, 0, 0],
    [0, 0, 0, 0], [NAN, 0, 0, 1], [math.inf, 0, 0, 0], [1, 0, 0], [1, 0, 0, 0, 0],
    [[1], [0], [0], [0]], np.ones((4, 1)), np.ones((2, 2)), "1234", [None, 0, 0, 0],
    {1: 0, 2: 0, 3: 0, 4: 0}, np.array(["a", "b", "c", "d"]), 7,
])
def test_setpoint_quaternion_check_accepts_and_refuses_as_before(q):
    try:
        ref = _reference_check_q(q)
    except Exception as e:  # the same exception type and message
        with pytest.raises(type(e)) as got:
            codec.attitude_target_values(q, 0.5)
        assert str(got.value) == str(e)
        return
    assert list(codec.attitude_target_values(q, 0.5)[0]) == ref
