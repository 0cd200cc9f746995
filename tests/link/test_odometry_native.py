"""The compiled ODOMETRY builder (link._odometry) against the Python reference
(codec.odometry_from_fields through frames.decode_frame): the same Odometry field for field,
arrays bit for bit (NaN payloads and -0.0 included), the same CovarianceInfo, the same
DecodeError; the cases it hands to Python; the environment switch and the fallbacks."""

from __future__ import annotations

import math
import pathlib
import struct
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from repc_companion.link import bench_workloads as wl
from repc_companion.link import codec, covariance, frames, odometry_native
from repc_companion.link._mav import mavlink
from repc_companion.native import OptionalKernel

from .test_frames import assert_same

ODO = mavlink.MAVLink_odometry_message
CRC_EXTRA = bytes([ODO.crc_extra])
SIZE = ODO.unpacker.size  # 233
compiled = odometry_native.compiled
needs_c = pytest.mark.skipif(compiled is None, reason=f"not built: "
                             f"{odometry_native.UNAVAILABLE_REASON}")

NAN_W, SNAN_W, NEG_NAN_W = 0x7FC00000, 0x7F800001, 0xFFC12345
INF_W, NINF_W, NEG_ZERO_W, MAX_W = 0x7F800000, 0xFF800000, 0x80000000, 0x7F7FFFFF
F32_MAX = struct.unpack("<f", struct.pack("<I", MAX_W))[0]


@pytest.fixture(autouse=True)
def _restore_selection():
    yield
    odometry_native.select()


def bits(x: float) -> int:
    return struct.unpack("<I", struct.pack("<f", x))[0]


# float32 words, any bit pattern (signalling NaNs and NaN payloads too: packed as integers)
special = st.sampled_from([NAN_W, SNAN_W, NEG_NAN_W, INF_W, NINF_W, 0, NEG_ZERO_W, MAX_W,
                           0x80000001, 1, bits(-1.0), bits(1e-30)])
word = st.one_of(st.floats(width=32).map(bits), special, st.integers(0, 2**32 - 1))
finite_word = st.floats(-1e6, 1e6, width=32).map(bits)
nonneg_word = st.one_of(st.floats(0, F32_MAX, width=32).map(bits), st.just(NEG_ZERO_W))


def words(n, w=word):
    """n float32 words of ``w``, or n random bit patterns (cheaper to draw)."""
    raw = st.binary(min_size=4 * n, max_size=4 * n).map(lambda b: list(struct.unpack(f"<{n}I", b)))
    return st.one_of(st.lists(w, min_size=n, max_size=n), raw)

DIAG = (0, 6, 11, 15, 18, 20)
OFF = tuple(k for k in range(21) if k not in DIAG)


@st.composite
def triangle(draw):
    kind = draw(st.sampled_from(["unknown", "diag_nan", "diag_zero", "diag_mixed", "random",
                                 "bad_diag", "offdiag"]))
    if kind == "random":
        return draw(words(21))
    tri = [0] * 21
    if kind == "unknown":
        return [draw(st.sampled_from([NAN_W, SNAN_W, NEG_NAN_W])), *draw(words(20))]
    diag = draw(st.lists(nonneg_word, min_size=6, max_size=6))
    if kind == "bad_diag":  # one non-finite or negative diagonal element
        diag[draw(st.integers(0, 5))] = draw(st.sampled_from(
            [INF_W, NINF_W, SNAN_W, NEG_NAN_W, bits(-1e-3), bits(-5.0)]))
    off_w = {"diag_nan": st.sampled_from([NAN_W, SNAN_W, NEG_NAN_W]),
             "diag_zero": st.sampled_from([0, NEG_ZERO_W]),
             "diag_mixed": st.sampled_from([0, NEG_ZERO_W, NAN_W, INF_W, NINF_W, SNAN_W]),
             "bad_diag": st.sampled_from([0, NAN_W]),
             "offdiag": st.one_of(st.sampled_from([0, NAN_W]), finite_word)}[kind]
    for k, v in zip(DIAG, diag, strict=True):
        tri[k] = v
    for k in OFF:
        tri[k] = draw(off_w)
    return tri


frame_ids = st.sampled_from([1, 20] * 6 + [0, 12, 255])
child_ids = st.sampled_from([12, 1, 20, 8, 0] * 4 + [21, 7, 255])
quats = st.one_of(words(4, finite_word), st.just([0] * 4), st.just([NEG_ZERO_W] * 4),
                  st.lists(st.floats(-1, 1, width=32).map(bits), min_size=4, max_size=4),
                  words(4))
vecs = st.one_of(st.lists(finite_word, min_size=3, max_size=3), words(3))

_PAYLOAD = struct.Struct("<Q" + "I" * 55 + "BBBBB")


def payload(t_us, pos, q, vel, rates, pose, velc, frame_id, child, reset, est, quality):
    return _PAYLOAD.pack(t_us, *pos, *q, *vel, *rates, *pose, *velc, frame_id, child, reset,
                         est, quality)


def frame(body: bytes, seq=7, src=(1, 1)) -> bytes:
    """A MAVLink 2 ODOMETRY frame of ``body`` (trailing zeros stripped, as senders do)."""
    return frames.frame_v2(ODO.id, CRC_EXTRA, body, seq, *src)


def decoded(buf: bytes, impl: str, start: int = 0):
    # the builder set directly (select("c") refuses under REPC_LINK_KERNELS=python)
    odometry_native.fast = None if impl == "python" else compiled.odometry
    try:
        return ("ok", frames.decode_frame(buf, start))
    except codec.DecodeError as e:
        return ("error", str(e))


def same_both(buf: bytes, start: int = 0):
    """decode_frame with the Python builder and with the compiled one: the same outcome."""
    ref, got = decoded(buf, "python", start), decoded(buf, "c", start)
    assert ref[0] == got[0], (ref, got)
    if ref[0] == "error":
        assert ref[1] == got[1]
        return ref
    (s_ref, v_ref), (s_got, v_got) = ref[1], got[1]
    assert s_ref == s_got
    if s_ref == frames.DECODED:
        assert_same(v_ref, v_got)
        for name in ("pose_cov_info", "vel_cov_info"):  # the shared constants themselves
            if getattr(v_ref, name) in odometry_native._INFOS:
                assert getattr(v_ref, name) is getattr(v_got, name)
    else:
        assert v_ref is None and v_got is None
    return ref


def compiled_or_none(buf: bytes, start: int = 0):
    """The compiled builder alone (None: it hands the frame to Python)."""
    return compiled.odometry(buf, start)


# --------------------------------------------------------------------------- properties


@needs_c
@settings(max_examples=300, deadline=None, derandomize=True)
@given(t_us=st.integers(0, 2**64 - 1), pos=vecs, q=quats, vel=vecs, rates=vecs,
       pose=triangle(), velc=triangle(), frame_id=frame_ids, child=child_ids,
       reset=st.integers(0, 255), est=st.integers(0, 255), quality=st.integers(0, 255),
       cut=st.one_of(st.none(), st.none(), st.integers(1, SIZE - 1),
                     st.integers(SIZE - 4, SIZE - 1), st.binary(min_size=1, max_size=22)),
       src=st.tuples(st.integers(0, 255), st.integers(0, 255)))
def test_compiled_builder_equals_python_builder(t_us, pos, q, vel, rates, pose, velc,
                                                frame_id, child, reset, est, quality, cut,
                                                src):
    body = payload(t_us, pos, q, vel, rates, pose, velc, frame_id, child, reset, est,
                   quality)
    if isinstance(cut, int):  # a payload cut short (whatever its last bytes): zero-extended
        body = body[:cut]
    elif isinstance(cut, bytes):  # a newer dialect's longer payload: the known prefix
        body += cut
    buf = frame(body, src=src)
    kind = same_both(buf)[0]
    fast = compiled_or_none(buf)
    event("compiled" if fast is not None else f"python ({kind})")
    if fast is not None:
        ref = decoded(buf, "python")
        assert ref[0] == "ok"
        assert_same(ref[1][1], fast)
    # the whole datagram (one frame): the same builder after framing and CRC in C
    (_k, _a, _b, status, whole), = compiled.scan_datagram(buf, True)
    assert (whole is None) == (fast is None) and (status == frames.DECODED) == (fast is not None)
    if whole is not None:
        assert_same(fast, whole)


@needs_c
@settings(max_examples=100, deadline=None, derandomize=True)
@given(q=quats, vel=st.lists(finite_word, min_size=3, max_size=3), pose=triangle(),
       velc=triangle(),
       frame_id=st.sampled_from([1, 20]), child=st.sampled_from([12, 1, 20, 8, 0]))
def test_supported_frames_with_diagonal_covariances_are_compiled(q, vel, pose, velc,
                                                                 frame_id, child):
    """What PX4 sends (diagonal or unknown covariances, finite velocity) never goes to
    Python."""
    body = payload(123, [bits(1.0)] * 3, q, vel, [0] * 3, pose, velc, frame_id, child, 1, 2, 3)
    buf = frame(body)
    needs_psd = any(_needs_psd(t) for t in (pose, velc))
    fast = compiled_or_none(buf)
    assert (fast is None) == needs_psd
    same_both(buf)


def _needs_psd(tri_words) -> bool:
    """The Python path's PSD test runs: a known covariance with a non-zero finite
    off-diagonal."""
    tri = struct.unpack("<21f", struct.pack("<21I", *tri_words))
    _sq, info = covariance.unpack_upper_triangle_square(list(tri), 6)
    if not info.known:
        return False
    return any(tri[k] - tri[k] == 0.0 and tri[k] != 0.0 for k in OFF)


# --------------------------------------------------------------------------- cases


def _px4_like(child=12, q=(0.9, 0.1, -0.2, 0.3), vel=(1.5, -0.25, 0.125), pose_off=NAN_W,
              vel_off=NAN_W, frame_id=1):
    tri = lambda d, off: [bits(d[DIAG.index(k)]) if k in DIAG else off  # noqa: E731
                          for k in range(21)]
    return payload(2**40 + 5, [bits(v) for v in (1.0, -2.0, -3.5)], [bits(v) for v in q],
                   [bits(v) for v in vel], [bits(v) for v in (0.01, -0.02, 0.03)],
                   tri((0.01, 0.02, 0.03, 1e-3, 2e-3, 3e-3), pose_off),
                   tri((0.1, 0.2, 0.3, 0.4, 0.5, 0.6), vel_off), frame_id, child, 4, 3, 200)


@needs_c
@pytest.mark.parametrize("child", [12, 1, 20, 8, 0])
@pytest.mark.parametrize("off", [NAN_W, 0, NEG_ZERO_W])
def test_px4_like_frames_are_compiled_and_equal(child, off):
    buf = frame(_px4_like(child=child, pose_off=off, vel_off=off))
    fast = compiled_or_none(buf)
    assert fast is not None
    assert fast.quality_pct == 200 - 256 and fast.src_system == 1
    expected = covariance.KNOWN_PARTIAL if off == NAN_W else covariance.KNOWN_FULL
    assert fast.pose_cov_info is expected and fast.vel_cov_info is expected
    same_both(buf)


@needs_c
@pytest.mark.parametrize("body, why", [
    (_px4_like(frame_id=12), "frame_id not LOCAL_NED/LOCAL_FRD: DecodeError"),
    (_px4_like(child=21), "unsupported child_frame_id: DecodeError"),
    (_px4_like(frame_id=16), "legacy VISION_NED: the Python builder takes it"),
    (_px4_like(frame_id=14, child=14), "legacy MOCAP_NED pose and velocity"),
    (_px4_like(frame_id=17), "legacy VISION_ENU: DecodeError"),
    (_px4_like(pose_off=bits(1e-4)), "pose covariance needs the PSD test"),
    (_px4_like(vel_off=bits(-1e-4)), "velocity covariance needs the PSD test"),
    (_px4_like(vel=(1.0, float("inf"), 0.0)), "BODY_FRD velocity not finite"),
    (_px4_like(vel=(float("nan"), 0.0, 0.0)), "BODY_FRD velocity not finite"),
])
def test_what_the_compiled_builder_hands_to_python(body, why):
    buf = frame(body)
    assert compiled_or_none(buf) is None, why
    same_both(buf)


@needs_c
def test_zero_quaternion_and_unknown_covariances():
    body = payload(1, [0] * 3, [0] * 4, [bits(1.0)] * 3, [0] * 3, [NAN_W] + [0] * 20,
                   [SNAN_W] * 21, 1, 12, 0, 0, 0)
    buf = frame(body)
    fast = compiled_or_none(buf)
    assert fast is not None and fast.pose_cov is None and fast.vel_cov is None
    assert fast.pose_cov_info is covariance.UNKNOWN_FIRST_NAN
    assert fast.q_wxyz.tobytes() == struct.pack("<4d", *codec._NAN_QUAT)
    same_both(buf)


@needs_c
@pytest.mark.parametrize("style", wl.ODOMETRY_STYLES)
def test_state_datagram_frames_in_place(style):
    """Frames inside a datagram (start > 0): the bench's PX4-like and plant datagrams."""
    data = wl.state_datagram(style)
    starts = [a for kind, a, _b in frames.split_frames(data)
              if kind == frames.V2 and frames.msg_id_v2(data, a) == ODO.id]
    assert starts
    for a in starts:
        same_both(data, a)
        if style == "px4":
            assert compiled_or_none(data, a) is not None


@needs_c
def test_truncated_frames_and_odd_arguments():
    buf = frame(_px4_like())
    # a frame whose length byte runs past the datagram, a bad start: Python decides
    assert compiled_or_none(buf[:40]) is None
    assert compiled_or_none(buf, len(buf)) is None
    assert compiled_or_none(buf, -1) is None
    assert compiled_or_none(bytearray(buf)) is None  # not bytes: Python path
    with pytest.raises(TypeError):
        compiled.odometry(buf)
    # everything after the time and frame ids zero: a 1-byte payload
    short = frame(payload(0, [0] * 3, [0] * 4, [0] * 3, [0] * 3, [0] * 21, [0] * 21, 0, 0, 0,
                          0, 0))
    assert short[1] == 1
    kind, text = same_both(short)
    assert kind == "error" and text.startswith("ODOMETRY frame_id 0 not LOCAL_NED/LOCAL_FRD")


def _built(data):
    """The Odometry values the datagram scan built in C (None: not bytes)."""
    chunks = compiled.scan_datagram(data, True)
    return None if chunks is None else [v for *_x, st, v in chunks if st == frames.DECODED]


@needs_c
def test_the_scan_builds_the_state_sample_only_from_a_clean_frame():
    buf = frame(_px4_like())
    (value,) = _built(buf)
    assert_same(value, compiled_or_none(buf))
    bad_crc = bytearray(buf)
    bad_crc[-1] ^= 0x01
    flipped = bytearray(buf)
    flipped[12] ^= 0x40                      # a payload bit: the CRC no longer matches
    flags = bytearray(buf)
    flags[2] = 0x04                          # an incompat flag other than SIGNED
    att = frames.frame_v2(31, bytes([mavlink.MAVLink_attitude_quaternion_message.crc_extra]),
                          bytes(32), 1, 1, 1)
    for data in (bytes(bad_crc), bytes(flipped), bytes(flags), buf[:-1], att, b""):
        assert _built(data) == []
    assert _built(bytearray(buf)) is None    # not bytes: the Python path
    assert len(_built(buf + b"\x00" + buf)) == 2      # around garbage, both
    # a truncated payload (trailing zeros stripped) is still one clean frame
    short = frame(_px4_like()[:230] + bytes(3))     # reset counter, estimator, quality 0
    assert short[1] == 230
    (value,) = _built(short)
    assert_same(value, compiled_or_none(short))


@needs_c
def test_deferred_odometry_keeps_the_python_builder():
    buf = frame(_px4_like())
    odometry_native.fast = compiled.odometry
    status, (build, args) = frames.decode_frame(buf, 0, frozenset({ODO.id}))
    assert status == frames.DEFERRED
    calls = []
    odometry_native.fast = lambda *a: calls.append(a)        # the compiled one: never called
    assert_same(build(*args), compiled_or_none(buf))
    assert calls == []


# --------------------------------------------------------------------------- selection


def test_env_var_forces_the_python_builder(monkeypatch):
    buf = frame(_px4_like())
    calls = []
    for value in ("python", "numpy", " Python "):
        monkeypatch.setenv(odometry_native.ENV_VAR, value)
        assert odometry_native.select() == "python"
        assert odometry_native.fast is None
        assert odometry_native.describe().startswith("python")
    if compiled is not None:
        monkeypatch.setattr(compiled, "odometry", lambda *a: calls.append(a))  # never called
        status, value = frames.decode_frame(buf, 0)
        assert status == frames.DECODED and isinstance(value, codec.Odometry)
        assert calls == []
        with pytest.raises(ValueError, match="not available"):
            odometry_native.select("c")
        monkeypatch.delenv(odometry_native.ENV_VAR)
        assert odometry_native.select() == "c" and odometry_native.describe() == "c"


def test_missing_or_stale_extension_falls_back(monkeypatch):
    missing = OptionalKernel("repc_companion.link._no_such_odometry",
                             odometry_native.ENV_VAR, "compiled ODOMETRY builder", api=1)
    assert missing.compiled is None and "not built" in missing.unavailable_reason
    if compiled is not None:
        stale = OptionalKernel("repc_companion.link._odometry", odometry_native.ENV_VAR,
                               "compiled ODOMETRY builder", api=compiled.API + 1)
        assert stale.compiled is None and "stale" in stale.unavailable_reason
    monkeypatch.setattr(odometry_native, "compiled", None)
    monkeypatch.setattr(odometry_native, "UNAVAILABLE_REASON", missing.unavailable_reason)
    monkeypatch.delenv(odometry_native.ENV_VAR, raising=False)
    assert odometry_native.select() == "python" and odometry_native.fast is None
    assert "not built" in odometry_native.describe()
    with pytest.raises(ValueError, match="not built"):
        odometry_native.select("c")
    with pytest.raises(ValueError, match="impl must be"):
        odometry_native.select("numpy")
    buf = frame(_px4_like())
    status, value = frames.decode_frame(buf, 0)
    assert status == frames.DECODED
    assert_same(value, codec.odometry_from_fields(
        *frames._HOT[ODO.id][3](ODO.unpacker.unpack(buf[10:10 + buf[1]]
                                                    + bytes(SIZE - buf[1]))), 1, 1))


@needs_c
def test_layout_guard_accepts_this_build():
    assert odometry_native._layout_problem(compiled) == ""
    assert compiled.API == odometry_native.API


def test_import_without_the_extension_runs_the_python_builder():
    """A fresh interpreter where the extension cannot be imported (as without a compiler)."""
    code = (
        "import sys; sys.modules['repc_companion.link._odometry'] = None\n"
        "from repc_companion.link import frames, odometry_native as o\n"
        "from tests.link.test_odometry_native import frame, _px4_like\n"
        "assert o.compiled is None and o.fast is None, o.describe()\n"
        "status, v = frames.decode_frame(frame(_px4_like()), 0)\n"
        "assert status == frames.DECODED and v.vel_cov is not None\n"
        "print(o.describe())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=pathlib.Path(__file__).parents[2], check=True).stdout
    assert out.startswith("python (compiled ODOMETRY builder not built")


# --------------------------------------------------------------------------- setpoint out


def _python_frame(q, thrust, mask, seq, sys_id, comp_id, boot, tsys, tcomp):
    """What the connection packs without the compiled packer: ("ok", frame) or the error."""
    try:
        qq, rates, thr = codec.attitude_target_values(q, thrust, mask)
        return "ok", frames.set_attitude_target_frame(seq, sys_id, comp_id, boot, tsys, tcomp,
                                                      mask, qq, rates, thr, None)
    except (ValueError, struct.error) as e:
        return "error", type(e)


any_double = st.floats(allow_nan=True, allow_infinity=True)
q_values = st.one_of(st.lists(st.floats(-2, 2), min_size=4, max_size=4),
                     st.lists(any_double, min_size=4, max_size=4),
                     st.lists(st.floats(-1e-7, 1e-7), min_size=4, max_size=4))


@needs_c
@settings(max_examples=400, deadline=None, derandomize=True)
@given(q=q_values, kind=st.sampled_from(["tuple", "list", "array"]),
       thrust=st.one_of(st.floats(-0.5, 1.5), any_double, st.just(-0.0)),
       mask=st.integers(0, 255), seq=st.integers(0, 255), ids=st.tuples(*[st.integers(0, 255)] * 4),
       boot=st.integers(0, 2**32 - 1))
def test_compiled_setpoint_frame_equals_the_python_packing(q, kind, thrust, mask, seq, ids,
                                                           boot):
    """Byte for byte where the compiled packer answers; where it declines (None), the Python
    packs or raises as before. It answers every finite, non-zero, unsigned case of the loop."""
    qv = {"tuple": tuple(q), "list": list(q), "array": np.array(q, dtype=np.float64)}[kind]
    sys_id, comp_id, tsys, tcomp = ids
    got = compiled.attitude_target_frame(qv, thrust, mask, seq, sys_id, comp_id, boot, tsys,
                                         tcomp)
    ref = _python_frame(qv, thrust, mask, seq, sys_id, comp_id, boot, tsys, tcomp)
    if got is not None:
        assert ref == ("ok", got)
        event("compiled")
        return
    event(f"python ({ref[0]})")
    finite = all(map(math.isfinite, q)) and math.isfinite(thrust)
    norm = math.sqrt(sum(v * v for v in q)) if finite else 0.0
    # declined only where the Python raises, or for type_mask 0 (trailing-zero stripping)
    assert ref[0] == "error" or mask == 0 or not finite or norm < 1e-6 or mask & 32


@needs_c
def test_compiled_setpoint_frame_declines_what_python_decides():
    q = (0.9, 0.1, -0.2, 0.3)
    pack = compiled.attitude_target_frame
    assert pack(q, 0.5, 7, 0, 1, 191, 0, 1, 1) is not None
    for args in [((1.0, 0.0, 0.0), 0.5, 7), ((1.0, 0.0, 0.0, 0.0, 0.0), 0.5, 7),
                 (np.array(q, dtype=np.float32), 0.5, 7), (np.array([q]), 0.5, 7),
                 ((np.float64(1.0), 0.0, 0.0, 0.0), 0.5, 7), (("1", 0, 0, 0), 0.5, 7),
                 (q, "0.5", 7), (q, 0.5, 0), (q, 0.5, 32 | 7), (q, 0.5, 256), (q, 0.5, -1),
                 ((0.0, 0.0, 0.0, 1e-7), 0.5, 7), ((math.nan, 0, 0, 0), 0.5, 7),
                 (q, math.inf, 7), (None, 0.5, 7)]:
        assert pack(*args, 0, 1, 191, 0, 1, 1) is None, args
    assert pack(q, 0.5, 7, 256, 1, 191, 0, 1, 1) is None            # seq out of range
    assert pack(q, 0.5, 7, 0, 1, 191, 2**32, 1, 1) is None          # time_boot_ms
    assert pack(q, 0.5, 7, 0, 1, 191, -1, 1, 1) is None
    with pytest.raises(TypeError):
        pack(q, 0.5, 7)
    # ints are floats to float(): [1, 0, 0, 0] packs as (1.0, 0.0, 0.0, 0.0)
    assert pack([1, 0, 0, 0], 1, 7, 3, 1, 191, 9, 1, 1) == \
        _python_frame([1, 0, 0, 0], 1, 7, 3, 1, 191, 9, 1, 1)[1]


# --------------------------------------------------------------------------- datagram scan


_HOT_MSGS = {
    "odo": lambda i: frame(_px4_like(), seq=i),
    "odo_psd": lambda i: frame(_px4_like(pose_off=bits(0.001)), seq=i),  # needs the PSD test
    "odo_flu": lambda i: frame(_px4_like(frame_id=21), seq=i),           # DecodeError
    "att": lambda i: frames.frame_v2(
        31, bytes([mavlink.MAVLink_attitude_quaternion_message.crc_extra]),
        struct.pack("<I7f", 5, 1, 0, 0, 0, 0.1, 0.2, 0.3), i, 1, 1),
    "hb": lambda i: frames.frame_v2(0, bytes([mavlink.MAVLink_heartbeat_message.crc_extra]),
                                    struct.pack("<IBBBBB", 6 << 16, 2, 12, 129, 4, 3), i, 1, 1),
    "unknown": lambda i: frames.frame_v2(59999, b"\x00", b"\x07\x08", i, 1, 1),
    "v1": lambda i: bytes([0xFE, 2, i, 1, 1, 2]) + b"\x01\x02" + b"\x00\x00",
    "garbage": lambda i: b"\x00\x01garbage",
}


def _mutate(buf: bytes, how: str) -> bytes:
    b = bytearray(buf)
    if how == "crc":
        b[-1] ^= 0x55
    elif how == "flags":
        b[2] = 0x04
    elif how == "signed":        # the signature block follows (13 bytes, not verified here)
        b[2] = frames.IFLAG_SIGNED
        b += bytes(13)
    return bytes(b)


@needs_c
@settings(max_examples=300, deadline=None, derandomize=True)
@given(pieces=st.lists(st.tuples(st.sampled_from(sorted(_HOT_MSGS)),
                                 st.sampled_from(["", "", "crc", "flags", "signed"])),
                       min_size=1, max_size=6),
       cut=st.one_of(st.none(), st.integers(1, 40)), build=st.booleans())
def test_datagram_scan_equals_split_frames_and_decode_frame(pieces, cut, build):
    parts = []
    for i, (name, how) in enumerate(pieces):
        p = _HOT_MSGS[name](i)
        parts.append(_mutate(p, how) if how and name not in ("v1", "garbage") else p)
    data = b"".join(parts)
    if cut is not None:                      # a truncated last frame
        data = data[:max(1, len(data) - cut)]
    scan = frames.scan()
    assert scan is not None
    got = scan(data, build)
    ref = frames.split_frames(data)
    assert [(k, a, b) for k, a, b, _s, _v in got] == ref
    defer = frozenset() if build else frozenset({ODO.id})
    odometry_native.fast = compiled.odometry
    for kind, a, _b, status, value in got:
        if kind != frames.V2:
            assert status is None and value is None
            continue
        try:
            want = frames.decode_frame(data, a, defer)
        except codec.DecodeError as e:
            want = ("error", str(e))
        if status == frames.CHECKED:
            assert value is None
            try:
                status, value = frames.decode_checked(data, a, defer)
            except codec.DecodeError as e:
                status, value = "error", str(e)
        assert status == want[0]
        if status == frames.DECODED:
            assert_same(value, want[1])
        elif status == frames.DEFERRED:
            assert value[0] is want[1][0] and len(value[1]) == len(want[1][1])
            built = []
            for build_fn, args in (value, want[1]):
                try:
                    built.append(build_fn(*args))
                except codec.DecodeError as e:
                    built.append(str(e))
            if isinstance(built[0], str):
                assert built[0] == built[1]
            else:
                assert_same(*built)
        elif status == "error":
            assert value == want[1]
        else:
            assert value is None and want[1] is None
        event(f"status {status}")


@needs_c
def test_datagram_scan_builds_the_state_sample_and_follows_the_selection(monkeypatch):
    data = _HOT_MSGS["att"](0) + _HOT_MSGS["odo"](1)
    got = frames.scan()(data, True)
    assert [s for *_x, s, _v in got] == [frames.CHECKED, frames.DECODED]
    assert_same(got[1][4], compiled_or_none(data, got[1][1]))
    assert frames.scan()(data, False)[1][3] == frames.CHECKED     # deferred: not built
    assert frames.scan()(bytearray(data), True) is None           # not bytes: Python path
    monkeypatch.setenv(odometry_native.ENV_VAR, "python")
    odometry_native.select()
    assert frames.scan() is None
