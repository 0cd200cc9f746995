"""The compiled state estimate (service._estimate) against the Python reference
(ControlCycle._estimate_py); the selection, the environment switch and the fallbacks.

Bound: 0 ulp. x, cov and V must be the reference's bit for bit (compared as bytes: the sign of
a zero and NaN payloads included), cov_ok and finite the same objects, the two sources the
same strings, and V's identity behaviour the same: the SAME read-only V object as the last
call when the six variances repeat, a new one (stored in measurement_noise._LAST_V) when they
change. Both models: n = 9 (the lag model, the demo scenarios' default) and n = 6 (no
scenario has it: the scenario with vehicle.attitude_lag_s null).
"""

from __future__ import annotations

import math
import pathlib
import struct
import subprocess
import sys
import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.config import build_settings
from repc_companion.demo.run import demo_config
from repc_companion.link import codec, covariance, frames, measurement_noise
from repc_companion.link._mav import mavlink
from repc_companion.link.measurement_noise import NoiseMapping, measurement_noise_from_odometry
from repc_companion.native import OptionalKernel
from repc_companion.service import estimate_native
from repc_companion.service.cycle import ControlCycle

compiled = estimate_native.compiled
needs_c = pytest.mark.skipif(compiled is None,
                             reason=f"not built: {estimate_native.UNAVAILABLE_REASON}")
HYP = dict(derandomize=True, deadline=None)
ODO = mavlink.MAVLink_odometry_message


@pytest.fixture(autouse=True)
def _selection(monkeypatch):
    monkeypatch.delenv(estimate_native.ENV_VAR, raising=False)
    estimate_native.select()
    saved = measurement_noise._LAST_V[0]
    yield
    measurement_noise._LAST_V[0] = saved
    monkeypatch.delenv(estimate_native.ENV_VAR, raising=False)
    estimate_native.select()


@pytest.fixture(scope="module")
def cycles(tmp_path_factory):
    """{9: the lag model's cycle, 6: the same scenario without the lag}."""
    out = {}
    for n, extra in ((9, {}), (6, {"vehicle": {"attitude_lag_s": None}})):
        cfg = demo_config("crosswind_linear", "robust-epc", 14550, 17447,
                          tmp_path_factory.mktemp(f"n{n}"), False, "px4", extra)
        cyc = ControlCycle(build_settings(cfg))
        assert cyc.ctrl.model.n == n
        out[n] = cyc
    return out


# --------------------------------------------------------------------------- helpers

def odometry(pos, vel, q, pose, pose_info, velc, vel_info, quality, kind="decoder"):
    """A codec.Odometry; ``kind`` "decoder": the arrays are read-only views of one
    np.frombuffer array, as the decoders make them; "plain": fresh np.array."""
    if kind == "decoder":
        parts = [pos, [math.nan] * 4 if q is None else q, vel, [0.0] * 3]
        parts += [np.asarray(c, float).ravel().tolist() for c in (pose, velc) if c is not None]
        flat = np.frombuffer(struct.pack(f"<{sum(map(len, parts))}d",
                                         *[v for p in parts for v in p]))
        arrs = [flat[0:3], flat[3:7], flat[7:10], flat[10:13]]
        k = 13
        covs = []
        for c in (pose, velc):
            if c is None:
                covs.append(None)
            else:
                covs.append(flat[k:k + 36].reshape(6, 6))
                k += 36
        p, qa, v, rates = arrs
        if q is None:
            qa = None
        pc, vc = covs
    else:
        p, v, rates = np.array(pos, float), np.array(vel, float), np.zeros(3)
        qa = None if q is None else np.array(q, float)
        pc = None if pose is None else np.array(pose, float)
        vc = None if velc is None else np.array(velc, float)
    return codec.Odometry(1, 1, 1, p, qa, v, rates, pc, pose_info, vc, vel_info, 0, quality,
                          0)


def c_estimate(cyc, odom, sources=False):
    return compiled.estimate(odom, cyc._a_filt, cyc._cov_template, cyc.ctrl.model.n,
                             cyc.s.noise, sources)


def assert_arrays(a, b, shape, writeable):
    assert type(a) is np.ndarray and a.dtype == b.dtype and a.shape == shape
    assert a.flags.c_contiguous and a.flags.writeable == writeable
    assert a.flags.owndata == b.flags.owndata
    assert a.tobytes() == b.tobytes(), (a, b)


def check(cyc, odom, last=None, answered=None):
    """C == Python (0 ulp, the V cache included) for one sample starting from the cache state
    ``last``; returns whether the kernel answered (not None)."""
    n = cyc.ctrl.model.n
    measurement_noise._LAST_V[0] = last
    ref = cyc._estimate_py(odom)
    ref_last = measurement_noise._LAST_V[0]
    measurement_noise._LAST_V[0] = last
    ref_noise = measurement_noise_from_odometry(odom, cyc.s.noise)
    measurement_noise._LAST_V[0] = last
    out = c_estimate(cyc, odom, True)
    got_last = measurement_noise._LAST_V[0]
    if answered is not None:
        assert (out is not None) == answered
    if out is not None:
        assert all(a.dtype == np.float64 for a in out[:3])
    if out is None:
        measurement_noise._LAST_V[0] = last
        got = cyc._estimate(odom)          # declined: the public method gives the reference
        got_last = measurement_noise._LAST_V[0]
        sources = None
    else:
        got, sources = out[:5], out[5:]
        measurement_noise._LAST_V[0] = last
        public = cyc._estimate(odom)       # the public method: the 5-tuple of the kernel
        assert type(public) is tuple and len(public) == 5
        for a, b in zip(public[:3], got[:3]):
            assert a.tobytes() == b.tobytes()
        assert public[3] is got[3] and public[4] is got[4]
        assert measurement_noise._LAST_V[0][0] == got_last[0]
    x, cov, V, ok, finite = got
    assert_arrays(x, ref[0], (n,), True)
    assert_arrays(cov, ref[1], (n, n), True)
    assert_arrays(V, ref[2], (6, 6), False)
    assert ok is ref[3] or (type(ok) is type(ref[3]) and ok == ref[3]), (ok, ref[3])
    assert finite is ref[4]
    if sources is not None:
        assert sources == (ref_noise.pos_source, ref_noise.vel_source)
    # the cache: the same V object when the variances repeat, else a new one stored
    if last is not None and last[0] == ref_last[0]:
        assert ref[2] is last[1] and V is last[1] and got_last is last
    else:
        assert ref[2] is ref_last[1] and V is got_last[1]
        assert V is not (None if last is None else last[1])
        assert type(got_last[0]) is tuple and got_last[0] == ref_last[0]
        assert [type(v) for v in got_last[0]] == [type(v) for v in ref_last[0]]
    return out is not None


# --------------------------------------------------------------------------- strategies

def _nan(payload: int, negative: bool) -> float:
    return struct.unpack("<d", struct.pack("<Q", (0xFFF8 if negative else 0x7FF8) << 48
                                           | payload))[0]


specials = st.sampled_from([0.0, -0.0, math.nan, -math.nan, _nan(1234, False), _nan(7, True),
                            math.inf, -math.inf, 1e300, -1e300, 5e-324, -5e-324, 1e-160,
                            1e-6, -1e-6, 9.80665, -9.80665, 1.7976931348623157e308])
any_float = st.one_of(st.floats(-100.0, 100.0), specials,
                      st.floats(allow_nan=True, allow_infinity=True))
finite_float = st.one_of(st.floats(-100.0, 100.0), st.floats(allow_nan=False,
                                                             allow_infinity=False))
vec3 = st.one_of(st.lists(finite_float, min_size=3, max_size=3),
                 st.lists(any_float, min_size=3, max_size=3))


@st.composite
def quats(draw):
    kind = draw(st.sampled_from(["none", "unit", "unit", "any", "nan"]))
    if kind == "none":
        return None
    if kind == "nan":
        return [math.nan] * 4
    if kind == "unit":
        q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
        nrm = float(np.linalg.norm(q))
        return (q / nrm).tolist() if nrm > 1e-6 else [1.0, 0.0, 0.0, 0.0]
    return draw(st.lists(any_float, min_size=4, max_size=4))


diag_value = st.one_of(st.floats(0.0, 4.0), st.just(0.0), st.just(-0.0), st.floats(-1.0, 0.0),
                       st.sampled_from([1e-12, 1e-5, 4e-4, 0.0025, 1e300, 5e-324]), specials)
INFOS = [covariance.KNOWN_FULL, covariance.KNOWN_PARTIAL, covariance.UNKNOWN_FIRST_NAN,
         covariance.NON_FINITE_DIAGONAL, covariance.NEGATIVE_DIAGONAL]


@st.composite
def infos(draw):
    kind = draw(st.sampled_from(["const", "const", "drawn", "other"]))
    if kind == "const":
        return draw(st.sampled_from(INFOS))
    if kind == "drawn":
        return covariance.CovarianceInfo(draw(st.sampled_from([True, False, 1, 0])),
                                         draw(st.booleans()),
                                         draw(st.sampled_from([True, False, 1, 0, 2])), "drawn")
    # not a CovarianceInfo: the kernel reads its ``usable`` attribute
    return types.SimpleNamespace(usable=draw(st.sampled_from([True, False, 1, 0, "", "y"])))


@st.composite
def covs(draw):
    """None or (6, 6) with any diagonal and off-diagonals, and an info (usable or not)."""
    if draw(st.integers(0, 4)) == 0:
        return None, draw(st.sampled_from(INFOS[2:]))
    m = np.zeros((6, 6))
    if draw(st.booleans()):
        m = np.array(draw(st.lists(any_float, min_size=36, max_size=36))).reshape(6, 6)
    for i in range(6):
        m[i, i] = draw(diag_value)
    return m, draw(infos())


qualities = st.one_of(st.integers(0, 100), st.sampled_from([-1, -2, -128, 101, 127, 255,
                                                             2**70, -(2**70)]))
# "messy" floats (every mantissa bit used: the rounding of each operation matters)
messy = st.integers(0, 2**53).map(lambda k: k / 2**53 * 60.0 - 30.0)
a_filts = st.one_of(st.just([0.0, 0.0, -9.80665]), st.lists(st.floats(-30.0, 30.0), min_size=3,
                                                           max_size=3),
                    st.lists(messy, min_size=3, max_size=3), vec3)


@st.composite
def samples(draw):
    pos, vel = draw(vec3), draw(vec3)
    (pose, pose_info), (velc, vel_info) = draw(covs()), draw(covs())
    return odometry(pos, vel, draw(quats()), pose, pose_info, velc, vel_info, draw(qualities),
                    draw(st.sampled_from(["decoder", "decoder", "plain"])))


class _Sub(np.ndarray):
    pass


def _with_a_filt(cyc, a):
    cyc._a_filt = np.array(a, float)


# --------------------------------------------------------------------------- C == Python


@needs_c
@pytest.mark.parametrize("n", [9, 6])
@settings(max_examples=500, **HYP)
@given(data=st.data())
def test_any_sample(cycles, n, data):
    cyc = cycles[n]
    a_saved = cyc._a_filt
    try:
        _with_a_filt(cyc, data.draw(a_filts))
        odom = data.draw(samples())
        # the kernel declines only a NaN in a_filt with a finite attitude (n > 6)
        q = odom.q_wxyz
        nan_a = (n > 6 and q is not None and all(map(math.isfinite, q.tolist()))
                 and any(map(math.isnan, cyc._a_filt.tolist())))
        last = data.draw(st.sampled_from(["none", "fresh", "same"]))
        if last == "fresh":
            last = ((0.1, 0.2, 0.3, 0.4, 0.5, 0.6), np.eye(6))
        elif last == "same":     # the variances this sample gives: its V must be reused
            measurement_noise._LAST_V[0] = None
            measurement_noise_from_odometry(odom, cyc.s.noise)
            last = measurement_noise._LAST_V[0]
        else:
            last = None
        check(cyc, odom, last, answered=not nan_a)
    finally:
        cyc._a_filt = a_saved


@needs_c
@pytest.mark.parametrize("n", [9, 6])
def test_seeded_flight_like_values(cycles, n):
    """Many random flight-like samples (full-mantissa values: every rounding shows)."""
    cyc = cycles[n]
    rng = np.random.default_rng(20261217)
    a_saved = cyc._a_filt
    try:
        for i in range(1500):
            cyc._a_filt = rng.uniform(-30.0, 30.0, 3)
            q = rng.normal(size=4)
            q = q / np.linalg.norm(q)
            d = rng.uniform(0.0, 0.01, 6) if i % 3 else rng.uniform(-1e-3, 1e-3, 6)
            pose, velc = np.diag(np.r_[d[:3], 1.0, 1.0, 1.0]), np.diag(np.r_[d[3:], 1.0, 1, 1])
            odom = odometry(rng.uniform(-50, 50, 3).tolist(), rng.uniform(-8, 8, 3).tolist(),
                            q.tolist(), pose, covariance.KNOWN_FULL if i % 5 else
                            covariance.NEGATIVE_DIAGONAL, velc, covariance.KNOWN_PARTIAL,
                            int(rng.integers(-1, 102)))
            check(cyc, odom, measurement_noise._LAST_V[0], answered=True)
    finally:
        cyc._a_filt = a_saved


@needs_c
@pytest.mark.parametrize("n", [9, 6])
@settings(max_examples=60, **HYP)
@given(seq=st.lists(samples(), min_size=2, max_size=8))
def test_sequences_keep_the_v_identity(cycles, n, seq):
    """A run of samples (variances repeating and changing) in two worlds, Python and C: the
    same values and the same pattern of V objects (reused when the variances repeat)."""
    cyc = cycles[n]
    worlds = {}
    for impl in ("python", "c"):
        measurement_noise._LAST_V[0] = None
        run = cyc._estimate_py if impl == "python" else cyc._estimate
        outs = [run(o) for o in seq]
        worlds[impl] = outs
    for (xp, cp, Vp, okp, fp), (xc, cc, Vc, okc, fc) in zip(worlds["python"], worlds["c"]):
        assert xp.tobytes() == xc.tobytes() and cp.tobytes() == cc.tobytes()
        assert Vp.tobytes() == Vc.tobytes() and okp == okc and fp is fc
    for i in range(1, len(seq)):
        same_p = worlds["python"][i][2] is worlds["python"][i - 1][2]
        same_c = worlds["c"][i][2] is worlds["c"][i - 1][2]
        assert same_p == same_c


@needs_c
@pytest.mark.parametrize("n", [9, 6])
def test_repeated_variances_reuse_v_and_a_change_makes_a_new_one(cycles, n):
    cyc = cycles[n]
    pose = np.diag([0.01, 0.02, 0.03, 1.0, 1.0, 1.0])
    good = covariance.KNOWN_FULL
    a = odometry([1.0, 2.0, -3.0], [0.1, 0.0, 0.2], [1.0, 0.0, 0.0, 0.0], pose, good, pose,
                 good, 80)
    b = odometry([1.5, 2.0, -3.0], [0.1, 0.3, 0.2], [1.0, 0.0, 0.0, 0.0], pose, good, pose,
                 good, 20)                  # other values, the same variances
    c = odometry([1.5, 2.0, -3.0], [0.1, 0.3, 0.2], [1.0, 0.0, 0.0, 0.0], pose * 2, good,
                 pose, good, 20)
    measurement_noise._LAST_V[0] = None
    assert check(cyc, a, None, answered=True)
    V1 = cyc._estimate(a)[2]
    assert cyc._estimate(b)[2] is V1 and not V1.flags.writeable
    V2 = cyc._estimate(c)[2]
    assert V2 is not V1 and measurement_noise._LAST_V[0][1] is V2
    assert cyc._estimate_py(c)[2] is V2     # the reference sees the kernel's cache
    assert check(cyc, a, measurement_noise._LAST_V[0], answered=True)


@needs_c
@pytest.mark.parametrize("n", [9, 6])
@pytest.mark.parametrize("quality", [-1, 0, 1, 37, 50, 99, 100, 101, 255])
def test_each_noise_rule(cycles, n, quality):
    """Covariance (floored and not), quality map, worst; missing / unusable covariances."""
    cyc = cycles[n]
    m = cyc.s.noise
    f = m.sigma_pos_best_m ** 2
    for pose_diag in ([f / 2, f, 2 * f], [0.0, -1.0, 3.0], [math.nan, 1.0, 1.0],
                      [math.inf, 1.0, 1.0], [1.0, 2.0, 3.0]):
        pose = np.diag([*pose_diag, 1.0, 1.0, 1.0])
        for pinfo in INFOS:
            for velc in (None, np.eye(6) * 0.5):
                odom = odometry([0.0, 1.0, -2.0], [0.0, 0.0, 0.5], [0.9, 0.1, -0.2, 0.3],
                                pose, pinfo, velc, covariance.KNOWN_PARTIAL, quality)
                check(cyc, odom, None, answered=True)
                out = c_estimate(cyc, odom, True)
                ref = measurement_noise_from_odometry(odom, m)
                assert out[5:] == (ref.pos_source, ref.vel_source)


@needs_c
@pytest.mark.parametrize("mapping", [
    NoiseMapping(), NoiseMapping(0.1, 0.1, 0.2, 0.2, 2.0),              # best == worst
    NoiseMapping(0.01, 3.0, 0.02, 7.5, 0.5), NoiseMapping(0.03, 0.9, 0.04, 1.1, 1.0),
    NoiseMapping(0.02, 0.5, 0.05, 1.0, 3.7), NoiseMapping(0.02, 0.5, 0.05, 1.0, math.inf),
    NoiseMapping(0.02, 0.5, 0.05, 1.0, 5e-324), NoiseMapping(1e-150, 1e150, 1e-200, 1.0, 7.0),
])
def test_quality_map_for_any_mapping(cycles, mapping):
    """sigma_from_quality's pow() at every quality, for several exponents and ranges."""
    for n in (9, 6):
        cyc = cycles[n]
        s_saved = cyc.s
        try:
            cyc.s = types.SimpleNamespace(noise=mapping)
            for quality in [*range(-2, 103), 127, -128]:
                odom = odometry([0.0, 1.0, -2.0], [0.0, 0.0, 0.5], None, np.eye(6),
                                covariance.NEGATIVE_DIAGONAL, None, covariance.KNOWN_FULL,
                                quality)
                check(cyc, odom, measurement_noise._LAST_V[0], answered=True)
        finally:
            cyc.s = s_saved


@needs_c
def test_real_decoded_odometry(cycles):
    """Frames built with pymavlink's message and decoded by frames.decode_frame."""
    for n in (9, 6):
        cyc = cycles[n]
        for q, cov0, quality in (((1.0, 0.0, 0.0, 0.0), 0.0004, 90),
                                 ((0.96, 0.0, 0.28, 0.0), math.nan, 50),
                                 ((0.0, 0.0, 0.0, 0.0), 0.01, -1)):
            cov = [cov0, 0, 0, 0, 0, 0, cov0, 0, 0, 0, 0, cov0, 0, 0, 0, 1, 0, 0, 1, 0, 1]
            msg = ODO(123, 1, 12, 1.0, -2.0, -3.0, list(q), 0.5, 0.1, -0.2, 0.0, 0.0, 0.1,
                      cov, cov, 0, 0, quality)
            body = msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))[10:-2]
            status, odom = frames.decode_frame(frames.frame_v2(ODO.id, bytes([ODO.crc_extra]),
                                                               body, 3, 1, 1), 0)
            assert status == frames.DECODED and type(odom) is codec.Odometry
            check(cyc, odom, None, answered=True)


# --------------------------------------------------------------------------- declined inputs


@needs_c
@pytest.mark.parametrize("n", [9, 6])
def test_other_inputs_are_the_references(cycles, n):
    cyc = cycles[n]
    pose = np.eye(6) * 0.01
    info = covariance.KNOWN_FULL
    base = dict(pos=[1.0, 2.0, 3.0], vel=[0.0, 0.5, 0.0], q=[1.0, 0.0, 0.0, 0.0], pose=pose,
                pose_info=info, velc=pose, vel_info=info, quality=90)
    good = odometry(**base, kind="plain")
    assert check(cyc, good, None, answered=True)

    def variant(**fields):
        vals = {f: getattr(good, f) for f in codec.Odometry.__slots__}
        vals.update(fields)
        return codec.Odometry(**vals)

    declined = [variant(pos_ned_m=good.pos_ned_m.astype(np.float32)),
                variant(vel_ned_m_s=good.vel_ned_m_s.astype(">f8")),
                variant(pose_cov=np.asfortranarray(pose + np.triu(np.ones((6, 6)), 1))),
                variant(pose_cov=np.eye(7)[:6, :6]),           # a non-contiguous view
                variant(vel_cov=pose.view(_Sub)),               # a subclass
                variant(pos_ned_m=np.zeros((1, 3))),
                variant(quality_pct=np.int64(50)), variant(quality_pct=True),
                variant(quality_pct=50.0)]
    if n > 6:
        declined += [variant(q_wxyz=np.zeros(3)), variant(q_wxyz=[1.0, 0.0, 0.0, 0.0])]
    for odom in declined:
        assert c_estimate(cyc, odom) is None
        try:
            cyc._estimate_py(odom)
        except Exception as exc:             # the reference's error, from the public method
            with pytest.raises(type(exc)):
                cyc._estimate(odom)
            continue
        check(cyc, odom, None, answered=False)
    # ints in the mapping: the reference's int arithmetic (and int V) is Python's
    s_saved = cyc.s
    try:
        cyc.s = types.SimpleNamespace(noise=NoiseMapping(1, 2, 1, 2, 2))
        check(cyc, variant(quality_pct=-1), None, answered=False)
        check(cyc, variant(quality_pct=30, pose_cov=None), None, answered=False)
    finally:
        cyc.s = s_saved
    # a_filt of another shape / dtype (n > 6 reads it; n = 6 does not)
    a_saved = cyc._a_filt
    try:
        cyc._a_filt = np.zeros(4)
        check(cyc, good if n == 6 else variant(q_wxyz=None), None, answered=n == 6)
    finally:
        cyc._a_filt = a_saved
    assert compiled.estimate(good, cyc._a_filt, cyc._cov_template, 5, cyc.s.noise, 0) is None
    assert compiled.estimate(good, cyc._a_filt, np.zeros((3, 3)), n, cyc.s.noise, 0) is None
    assert compiled.estimate(object(), cyc._a_filt, cyc._cov_template, n, cyc.s.noise,
                             0) is None


@needs_c
def test_missing_attributes_raise_what_the_reference_raises(cycles):
    cyc = cycles[9]
    odom = types.SimpleNamespace(pos_ned_m=np.zeros(3), vel_ned_m_s=np.zeros(3))
    with pytest.raises(AttributeError):
        cyc._estimate_py(odom)
    assert estimate_native.fast is not None
    with pytest.raises(AttributeError):
        cyc._estimate(odom)


def test_usable_is_read_from_the_slots_only_for_the_reference_property():
    if compiled is None:
        pytest.skip(f"not built: {estimate_native.UNAVAILABLE_REASON}")
    assert estimate_native._info_class() is covariance.CovarianceInfo
    for info in INFOS:
        assert info.usable == estimate_native._usable_reference(info)


# --------------------------------------------------------------------------- selection


def test_env_var_forces_the_python_reference(monkeypatch, cycles):
    cyc = cycles[9]
    odom = odometry([1.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], None,
                    covariance.UNKNOWN_FIRST_NAN, None, covariance.UNKNOWN_FIRST_NAN, 70)
    for value in ("python", "numpy", " Python "):
        monkeypatch.setenv(estimate_native.ENV_VAR, value)
        assert estimate_native.select() == "python"
        assert estimate_native.fast is None
        assert estimate_native.describe().startswith("python")
        with monkeypatch.context() as m:
            if compiled is not None:
                m.setattr(compiled, "estimate", lambda *a: 1 / 0)  # raises if it were chosen
                with pytest.raises(ValueError, match="not available"):
                    estimate_native.select("c")
            assert estimate_native.select() == "python"
            a, b = cyc._estimate(odom), cyc._estimate_py(odom)
            assert [v.tobytes() for v in a[:3]] == [v.tobytes() for v in b[:3]]
            assert a[3:] == b[3:]
    monkeypatch.delenv(estimate_native.ENV_VAR)
    if compiled is not None:
        assert estimate_native.select() == "c" and estimate_native.describe() == "c"
        assert estimate_native.fast is compiled.estimate
    assert estimate_native.select("python") == "python" and estimate_native.fast is None
    with pytest.raises(ValueError, match="impl must be"):
        estimate_native.select("numpy")


def test_missing_or_stale_extension_falls_back(monkeypatch, cycles):
    missing = OptionalKernel("repc_companion.service._no_such_estimate",
                             estimate_native.ENV_VAR, "compiled state estimate", api=1)
    assert missing.compiled is None and "not built" in missing.unavailable_reason
    if compiled is not None:
        assert compiled.API == estimate_native.API
        stale = OptionalKernel("repc_companion.service._estimate", estimate_native.ENV_VAR,
                               "compiled state estimate", api=compiled.API + 1)
        assert stale.compiled is None and "stale" in stale.unavailable_reason
    monkeypatch.setattr(estimate_native, "compiled", None)
    monkeypatch.setattr(estimate_native, "UNAVAILABLE_REASON", missing.unavailable_reason)
    assert estimate_native.select() == "python" and estimate_native.fast is None
    assert "not built" in estimate_native.describe()
    with pytest.raises(ValueError, match="not built"):
        estimate_native.select("c")
    cyc = cycles[6]
    odom = odometry([1.0, 0.0, -1.0], [0.0, 0.0, 0.0], None, np.eye(6), covariance.KNOWN_FULL,
                    np.eye(6), covariance.KNOWN_FULL, 70)
    a, b = cyc._estimate(odom), cyc._estimate_py(odom)
    assert [v.tobytes() for v in a[:3]] == [v.tobytes() for v in b[:3]]


_FRESH = (
    "import numpy as np\n"
    "from repc_companion.config import build_settings\n"
    "from repc_companion.demo.run import demo_config\n"
    "from repc_companion.link import codec, covariance as c\n"
    "from repc_companion.service import estimate_native as n\n"
    "from repc_companion.service.cycle import ControlCycle\n"
    "import pathlib, tempfile\n"
    "assert n.compiled is None and n.fast is None, n.describe()\n"
    "cfg = demo_config('crosswind_linear', 'robust-epc', 14550, 17447,\n"
    "                  pathlib.Path(tempfile.mkdtemp()), False, 'px4', {})\n"
    "cyc = ControlCycle(build_settings(cfg))\n"
    "o = codec.Odometry(1, 1, 1, np.zeros(3), np.array([1.0, 0, 0, 0]), np.ones(3),\n"
    "                   np.zeros(3), np.eye(6), c.KNOWN_FULL, np.eye(6), c.KNOWN_FULL, 0, 50, 0)\n"
    "a, b = cyc._estimate(o), cyc._estimate_py(o)\n"
    "assert all(u.tobytes() == v.tobytes() for u, v in zip(a[:3], b[:3])) and a[3:] == b[3:]\n"
    "print(n.describe())\n")


@pytest.mark.parametrize("prelude, expected", [
    ("import sys; sys.modules['repc_companion.service._estimate'] = None\n",
     "python (compiled state estimate not built"),
    ("import sys, types; m = types.ModuleType('repc_companion.service._estimate')\n"
     "m.API = -1; m.estimate = m.configure = lambda *a: 1 / 0\n"  # an older argument list
     "sys.modules[m.__name__] = m\n",
     "python (compiled state estimate is stale (API -1, expected"),
])
def test_fresh_interpreter_without_a_usable_extension(prelude, expected):
    """As without a compiler, or with a stale build (never called: it would raise)."""
    out = subprocess.run([sys.executable, "-c", prelude + _FRESH], capture_output=True,
                         text=True, cwd=pathlib.Path(__file__).parents[2], check=True).stdout
    assert out.startswith(expected), out
