"""The compiled attitude setpoint (vehicle._setpoint) against the Python reference
(attitude._thrust_vector_to_setpoint_py); the selection, the environment switch and the
fallbacks.

Bound: 0 ulp. Every float of the result (q, thrust_norm, thrust_n, u_applied, tilt) must be
bit for bit the reference's (the sign of a zero included) and the four flags identical. That
holds because the kernel does the reference's operations in the reference's order without FMA
contraction and calls the same libm for cos, sin, sqrt and atan2 (the 2-norms are
``attitude._norm2`` in both, not ``math.hypot``, whose algorithm differs between CPython
versions).
"""

from __future__ import annotations

import math
import pathlib
import struct
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.native import OptionalKernel
from repc_companion.vehicle import (
    HEXAROTOR_3_46KG,
    QUADROTOR_0_79KG,
    ThrustCurve,
    VehicleParams,
    attitude,
    setpoint_native,
)
from repc_companion.vehicle.attitude import _thrust_vector_to_setpoint_py as reference
from repc_companion.vehicle.attitude import thrust_vector_to_setpoint

compiled = setpoint_native.compiled
needs_c = pytest.mark.skipif(compiled is None,
                             reason=f"not built: {setpoint_native.UNAVAILABLE_REASON}")
HYP = dict(derandomize=True, deadline=None)


@pytest.fixture(autouse=True)
def _selection(monkeypatch):
    monkeypatch.delenv(setpoint_native.ENV_VAR, raising=False)
    setpoint_native.select()
    yield
    monkeypatch.delenv(setpoint_native.ENV_VAR, raising=False)
    setpoint_native.select()


def bits(x) -> bytes:
    assert type(x) is float, type(x)
    return struct.pack("<d", x)


def assert_same(a, b):
    """Bit for bit (0 ulp), flags and types included."""
    for arr_a, arr_b, n in ((a.q_wxyz, b.q_wxyz, 4),
                            (a.u_applied_ned_m_s2, b.u_applied_ned_m_s2, 3)):
        assert type(arr_a) is np.ndarray and arr_a.dtype == np.float64 and arr_a.shape == (n,)
        assert arr_a.flags.writeable and arr_a.flags.c_contiguous
        assert arr_a.tobytes() == arr_b.tobytes(), (arr_a, arr_b)
    for f in ("thrust_norm", "thrust_n", "tilt_rad"):
        assert bits(getattr(a, f)) == bits(getattr(b, f)), (f, getattr(a, f), getattr(b, f))
    for f in ("tilt_clamped", "thrust_saturated", "inverted_request", "invalid_input"):
        assert type(getattr(a, f)) is bool and getattr(a, f) == getattr(b, f), f


def run_c(u, yaw, params, curve=None, zyx=False):
    """The public function with the compiled kernel selected, checking that it ran."""
    assert setpoint_native.select("c") == "c"
    calls = []
    inner = setpoint_native.fast

    def spy(*args):
        out = inner(*args)
        calls.append((args, out))
        return out

    setpoint_native.fast = spy
    try:
        sp = thrust_vector_to_setpoint(u, yaw, params, curve, zyx)
    finally:
        setpoint_native.select()
    assert len(calls) == 1
    return sp, calls[0][1]


def check(u, yaw, params, curve=None, zyx=False):
    """C == Python (0 ulp) for one input, the kernel answering (not handing back to Python);
    returns the setpoint."""
    u = np.asarray(u, dtype=np.float64)
    ref = reference(u, yaw, params, curve, zyx)
    sp, out = run_c(u, yaw, params, curve, zyx)
    assert type(out) is tuple, out
    assert_same(sp, ref)
    return sp


# --------------------------------------------------------------------------- strategies

specials = st.sampled_from([0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300,
                            1.7976931348623157e308, -1.7976931348623157e308, 5e-324, -5e-324,
                            2.2250738585072014e-308, 1e-160, -1e-160, 1e6, 1e6 * (1 + 2**-52),
                            -1e6, 1e-12, 1e-6, -1e-6, 9.80665, -9.80665])
any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), specials,
                      st.floats(-1e3, 1e3), st.floats(-1e-300, 1e-300))
yaws = st.one_of(st.floats(-math.pi, math.pi), st.floats(-1e6, 1e6), any_float,
                 st.integers(-10, 10), st.floats(-4.0, 4.0).map(np.float64))
zyx_flags = st.sampled_from([False, True, 0, 1])


@st.composite
def flight_u(draw, params):
    """Around the envelope: tilt up to 2.5 tilt_max, |u| from 0 to 2 a_max, inverted too."""
    a_max = params.t_max_n / params.mass_kg
    tilt = draw(st.floats(0.0, 2.5)) * params.tilt_max_rad
    if draw(st.booleans()):
        tilt = draw(st.floats(0.0, math.pi))   # any direction, below the horizon included
    az = draw(st.floats(-math.pi, math.pi))
    mag = draw(st.one_of(st.floats(0.0, 2.0 * a_max), st.just(0.0),
                         st.floats(0.0, params.t_min_n / params.mass_kg)))
    return np.array([-math.sin(tilt) * math.cos(az) * mag, -math.sin(tilt) * math.sin(az) * mag,
                     -math.cos(tilt) * mag])


@st.composite
def vehicles(draw):
    if draw(st.booleans()):
        return draw(st.sampled_from([QUADROTOR_0_79KG, HEXAROTOR_3_46KG]))
    mass = draw(st.floats(0.05, 50.0))
    curve = ThrustCurve(hover_throttle=draw(st.floats(0.05, 0.95)), mass_kg=mass,
                        thr_mdl_fac=draw(st.one_of(st.floats(0.0, 1.0), st.sampled_from([0, 1]))),
                        gravity_m_s2=draw(st.sampled_from([9.80665, 9.81, 1.62, 10])))
    return VehicleParams("drawn", mass, draw(st.floats(0.0, 0.99)) * curve.hover_thrust_n,
                         draw(st.floats(0.01, 1.55)), curve)


@st.composite
def curves(draw, params):
    """None, params' own curve, or another one (the "cannot produce this thrust" branch)."""
    kind = draw(st.sampled_from(["none", "own", "other"]))
    if kind == "none":
        return None
    if kind == "own":
        return params.thrust_curve
    return ThrustCurve(hover_throttle=draw(st.floats(0.05, 0.95)),
                       mass_kg=draw(st.floats(0.05, 50.0)),
                       thr_mdl_fac=draw(st.floats(0.0, 1.0)))


# --------------------------------------------------------------------------- C == Python


@needs_c
@settings(max_examples=600, **HYP)
@given(st.data(), vehicles(), st.floats(-math.pi, math.pi), zyx_flags)
def test_flight_values(data, params, yaw, zyx):
    u = data.draw(flight_u(params))
    check(u, yaw, params, data.draw(curves(params)), zyx)


@needs_c
@settings(max_examples=800, **HYP)
@given(st.data(), st.lists(any_float, min_size=3, max_size=3), yaws, zyx_flags)
def test_any_floats(data, u, yaw, zyx):
    """Huge, tiny, subnormal, zero, NaN and infinite components and yaws."""
    params = data.draw(vehicles())
    check(u, yaw, params, data.draw(curves(params)), zyx)


@needs_c
@pytest.mark.parametrize("zyx", [False, True])
@pytest.mark.parametrize("u, flags", [
    # (tilt_clamped, thrust_saturated, inverted_request, invalid_input)
    ([0.0, 0.0, -9.80665], (False, False, False, False)),      # hover
    ([8.0, 0.0, -9.80665], (True, False, False, False)),       # tilt beyond 35 deg
    ([0.0, 0.0, -40.0], (False, True, False, False)),          # beyond a_max, vertical
    ([12.0, 0.0, -19.0], (False, True, False, False)),         # beyond a_max, tilted
    ([0.0, 0.0, -0.5], (False, True, False, False)),           # below a_min
    ([3.0, 4.0, 2.0], (True, True, True, False)),              # inverted
    ([0.0, 0.0, 0.0], (False, True, True, False)),             # zero request
    ([1e300, -1e300, -1e300], (True, True, False, False)),     # shrunk first
    ([math.nan, 0.0, -9.8], (False, False, False, True)),
    ([0.0, math.inf, -9.8], (False, False, False, True)),
])
def test_each_branch(u, flags, zyx):
    for yaw in (0.0, 0.7, -3.0):
        sp = check(u, yaw, QUADROTOR_0_79KG, None, zyx)
        assert (sp.tilt_clamped, sp.thrust_saturated, sp.inverted_request,
                sp.invalid_input) == flags


@needs_c
@pytest.mark.parametrize("yaw", [math.nan, math.inf, -math.inf])
def test_non_finite_yaw_is_level_at_yaw_zero(yaw):
    sp = check([1.0, 2.0, -9.0], yaw, QUADROTOR_0_79KG)
    assert sp.invalid_input and sp.saturated
    assert not (sp.tilt_clamped or sp.thrust_saturated or sp.inverted_request)
    np.testing.assert_array_equal(sp.q_wxyz, [1.0, 0.0, 0.0, 0.0])
    assert sp.u_applied_ned_m_s2.tolist() == [0.0, 0.0, -QUADROTOR_0_79KG.gravity_m_s2]


@needs_c
def test_other_curve_takes_the_isclose_branch():
    """A weaker curve than params' cannot produce a strong request: saturated, u scaled."""
    weak = ThrustCurve(hover_throttle=0.9, mass_kg=0.79, thr_mdl_fac=0.5)
    u = np.array([2.0, 1.0, -20.0])
    sp = check(u, 0.2, QUADROTOR_0_79KG, weak)
    assert sp.thrust_saturated and not sp.tilt_clamped
    assert sp.thrust_norm == 1.0 and sp.thrust_n == weak.t_max_n
    assert np.linalg.norm(sp.u_applied_ned_m_s2) < np.linalg.norm(u)
    # the same request through params' own curve is not saturated
    assert not check(u, 0.2, QUADROTOR_0_79KG).thrust_saturated


# --------------------------------------------------------------------------- inputs it declines


@needs_c
def test_only_the_loops_case_calls_the_kernel(monkeypatch):
    calls = []
    monkeypatch.setattr(setpoint_native, "fast", lambda *a: calls.append(a))  # -> None: Python
    u = np.array([1.0, 0.5, -9.0])
    own = QUADROTOR_0_79KG.thrust_curve

    class Curve(ThrustCurve):
        pass

    sub = Curve(own.hover_throttle, own.mass_kg, own.thr_mdl_fac)
    for args in ((u.tolist(), own), (u.astype(np.float32), own), (u.reshape(1, 3), own),
                 (u.view(np.matrix), own), (u, sub)):
        assert_same(thrust_vector_to_setpoint(args[0], 0.3, QUADROTOR_0_79KG, args[1]),
                    reference(args[0], 0.3, QUADROTOR_0_79KG, args[1]))
    assert calls == []
    # the loop's case does call it (here returning None: the reference answers)
    assert_same(thrust_vector_to_setpoint(u, 0.3, QUADROTOR_0_79KG, own),
                reference(u, 0.3, QUADROTOR_0_79KG, own))
    assert len(calls) == 1 and calls[0][:5] == (1.0, 0.5, -9.0, 0.3, False)
    assert calls[0][5] == attitude._kernel_consts(QUADROTOR_0_79KG, own)


@needs_c
@pytest.mark.parametrize("yaw, exc", [("north", TypeError), (10**400, OverflowError),
                                      (None, TypeError)])
def test_bad_yaw_raises_what_the_reference_raises(yaw, exc):
    u = np.array([0.0, 0.0, -9.0])
    with pytest.raises(exc):
        reference(u, yaw, QUADROTOR_0_79KG)
    assert setpoint_native.fast is not None
    with pytest.raises(exc):
        thrust_vector_to_setpoint(u, yaw, QUADROTOR_0_79KG)


def test_constants_cache_is_bounded_and_exact():
    own = QUADROTOR_0_79KG.thrust_curve
    k = attitude._kernel_consts(QUADROTOR_0_79KG, own)
    p = QUADROTOR_0_79KG
    assert k == (math.tan(p.tilt_max_rad), p.t_max_n / p.mass_kg, p.t_min_n / p.mass_kg,
                 p.mass_kg, p.gravity_m_s2, own.linear_share, own.t_max_n)
    for i in range(50):
        c = ThrustCurve(hover_throttle=0.3 + 0.01 * i, mass_kg=0.79)
        assert attitude._kernel_consts(p, c)[6] == c.t_max_n
        assert len(attitude._CONSTS) <= attitude._CONSTS_MAX
    assert attitude._kernel_consts(p, own) == k


# --------------------------------------------------------------------------- selection


def test_env_var_forces_the_python_reference(monkeypatch):
    u = np.array([3.0, -1.0, -12.0])
    for value in ("python", "numpy", " Python "):
        monkeypatch.setenv(setpoint_native.ENV_VAR, value)
        assert setpoint_native.select() == "python"
        assert setpoint_native.fast is None
        assert setpoint_native.describe().startswith("python")
        with monkeypatch.context() as m:
            if compiled is not None:
                m.setattr(compiled, "setpoint", lambda *a: 1 / 0)  # raises if it were chosen
                with pytest.raises(ValueError, match="not available"):
                    setpoint_native.select("c")
            assert setpoint_native.select() == "python"
            assert_same(thrust_vector_to_setpoint(u, 0.4, HEXAROTOR_3_46KG),
                        reference(u, 0.4, HEXAROTOR_3_46KG))
    monkeypatch.delenv(setpoint_native.ENV_VAR)
    if compiled is not None:
        assert setpoint_native.select() == "c" and setpoint_native.describe() == "c"
        assert setpoint_native.fast is compiled.setpoint
    assert setpoint_native.select("python") == "python" and setpoint_native.fast is None
    with pytest.raises(ValueError, match="impl must be"):
        setpoint_native.select("numpy")


def test_missing_or_stale_extension_falls_back(monkeypatch):
    missing = OptionalKernel("repc_companion.vehicle._no_such_setpoint",
                             setpoint_native.ENV_VAR, "compiled attitude setpoint", api=1)
    assert missing.compiled is None and "not built" in missing.unavailable_reason
    if compiled is not None:
        assert compiled.API == setpoint_native.API
        stale = OptionalKernel("repc_companion.vehicle._setpoint", setpoint_native.ENV_VAR,
                               "compiled attitude setpoint", api=compiled.API + 1)
        assert stale.compiled is None and "stale" in stale.unavailable_reason
    monkeypatch.setattr(setpoint_native, "compiled", None)
    monkeypatch.setattr(setpoint_native, "UNAVAILABLE_REASON", missing.unavailable_reason)
    assert setpoint_native.select() == "python" and setpoint_native.fast is None
    assert "not built" in setpoint_native.describe()
    with pytest.raises(ValueError, match="not built"):
        setpoint_native.select("c")
    u = np.array([0.5, 0.5, -9.0])
    assert_same(thrust_vector_to_setpoint(u, 1.0, QUADROTOR_0_79KG),
                reference(u, 1.0, QUADROTOR_0_79KG))


_FRESH = (
    "import numpy as np\n"
    "from repc_companion.vehicle import QUADROTOR_0_79KG as P, attitude, setpoint_native as n\n"
    "assert n.compiled is None and n.fast is None, n.describe()\n"
    "u = np.array([1.0, 2.0, -9.0])\n"
    "a = attitude.thrust_vector_to_setpoint(u, 0.5, P)\n"
    "b = attitude._thrust_vector_to_setpoint_py(u, 0.5, P)\n"
    "assert a.q_wxyz.tobytes() == b.q_wxyz.tobytes() and a.thrust_n == b.thrust_n\n"
    "print(n.describe())\n")


@pytest.mark.parametrize("prelude, expected", [
    ("import sys; sys.modules['repc_companion.vehicle._setpoint'] = None\n",
     "python (compiled attitude setpoint not built"),
    ("import sys, types; m = types.ModuleType('repc_companion.vehicle._setpoint')\n"
     "m.API = -1; m.setpoint = lambda *a: 1 / 0\n"      # a build from an older argument list
     "sys.modules[m.__name__] = m\n",
     "python (compiled attitude setpoint is stale (API -1, expected"),
])
def test_fresh_interpreter_without_a_usable_extension(prelude, expected):
    """As without a compiler, or with a stale build (never called: it would raise)."""
    out = subprocess.run([sys.executable, "-c", prelude + _FRESH], capture_output=True,
                         text=True, cwd=pathlib.Path(__file__).parents[2], check=True).stdout
    assert out.startswith(expected), out


@pytest.mark.parametrize("which", ["c", "python"])
@settings(max_examples=300, **HYP)
@given(u=st.lists(any_float, min_size=3, max_size=3), yaw=any_float)
def test_attitude_thrust_setpoint_is_the_full_setpoints_q_and_thrust(which, u, yaw):
    """What the loop sends: the (q, thrust_norm) of thrust_vector_to_setpoint, bit for bit,
    on the compiled path (q a tuple) and the Python one (q the array)."""
    if which == "c" and compiled is None:
        pytest.skip(f"not built: {setpoint_native.UNAVAILABLE_REASON}")
    saved = setpoint_native.fast
    if which == "python":
        setpoint_native.fast = None
    try:
        u = np.array(u, dtype=np.float64)
        full = thrust_vector_to_setpoint(u, yaw, QUADROTOR_0_79KG)
        q, thrust, u_realized = attitude.attitude_thrust_setpoint(u, yaw, QUADROTOR_0_79KG)
    finally:
        setpoint_native.fast = saved
    assert type(q) is (tuple if which == "c" else np.ndarray)
    assert np.asarray(q, dtype=np.float64).tobytes() == full.q_wxyz.tobytes()
    assert struct.pack("<d", thrust) == struct.pack("<d", full.thrust_norm)
    # the realized thrust acceleration when a limit changed the request, else None
    if full.tilt_clamped or full.thrust_saturated or full.inverted_request:
        assert u_realized.tobytes() == full.u_applied_ned_m_s2.tobytes()
    else:
        assert u_realized is None
