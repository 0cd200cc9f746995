"""The compiled box bounds (``control/_tube_kernel.c``) == the numpy path (eqs. 3, 7, 8).

The whole control suite runs on the compiled kernel by default; run it with
``REPC_CONTROL_KERNELS=numpy`` for the numpy path (both are run before a commit). Here: the
two implementations side by side on seeded random systems, hypothesis cases, the fallback
flag, bad arguments, and one closed loop flown with each.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.control import kernels
from repc_companion.control.lqr import finite_horizon_lqr
from repc_companion.control.robust_epc import Estimate, RobustEPC
from repc_companion.control.tube import (
    BeliefPropagator,
    _covariance_problem_reference,
    box_bounds,
    covariance_problem,
    diag_bounds,
    input_variances,
    propagate_belief,
)

from ._ctl import double_integrator_ab, quad_model, quad_settings
from .test_tube import _random_system

HYP = dict(derandomize=True, deadline=None)
needs_c = pytest.mark.skipif(kernels.compiled is None, reason=kernels.UNAVAILABLE_REASON)


@pytest.fixture(autouse=True)
def _kernel_env(monkeypatch):
    """These tests pick the implementation themselves, whatever REPC_CONTROL_KERNELS says."""
    monkeypatch.delenv(kernels.ENV_VAR, raising=False)


def _rel(x, y):
    scale = max(float(np.max(np.abs(y))), 1e-300) if y.size else 1.0
    return float(np.max(np.abs(x - y))) / scale if y.size else 0.0


def _both(a, b, gains, w, c, s0, v, level):
    out = []
    for impl in ("c", "numpy"):
        bp = BeliefPropagator(a, b, gains, w, c, impl=impl)
        assert bp.impl == impl
        out.append(bp.box(s0, v, level))
    return out


def _assert_same(got, ref, tol=1e-10):
    (dx_c, du_c, fast_c), (dx_n, du_n, fast_n) = got, ref
    assert fast_c == fast_n
    assert dx_c.shape == dx_n.shape and du_c.shape == du_n.shape
    assert _rel(dx_c, dx_n) <= tol, _rel(dx_c, dx_n)
    assert _rel(du_c, du_n) <= tol, _rel(du_c, du_n)


@needs_c
@pytest.mark.parametrize("seed", range(40))
def test_c_equals_numpy_seeded_random_systems(seed):
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _random_system(rng, singular=bool(seed % 4 == 3))
    level = float(rng.uniform(0.5, 30.0))
    got, ref = _both(a, b, gains, w, c, s0, v, level)
    _assert_same(got, ref)
    # and both are eqs. 7-8 of the direct recursion
    sig = propagate_belief(a, b, gains, s0, w, c, v)
    np.testing.assert_allclose(got[0], box_bounds(sig, level), rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(got[1], diag_bounds(input_variances(gains, sig), level),
                               rtol=1e-9, atol=1e-12 * max(1.0, float(got[1].max())))


@needs_c
@settings(max_examples=80, **HYP)
@given(seed=st.integers(0, 2**32 - 1), singular=st.booleans(),
       scale=st.sampled_from([1.0, 1e-3, 1e2]))
def test_c_equals_numpy_hypothesis(seed, singular, scale):
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _random_system(rng, singular=singular)
    _assert_same(*_both(a, b, gains, w, c, s0 * scale, v, 9.2))


@needs_c
def test_c_equals_numpy_product_settings():
    """The product quadrotor (double integrator per axis, N = 25), all measurement layouts,
    the cached products reused for several V."""
    s = quad_settings()
    a, b = double_integrator_ab(s.dt_s, 3)
    gains = finite_horizon_lqr(a, b, s.q, s.r, 25)
    rng = np.random.default_rng(5)
    for c in (np.eye(6), np.hstack([np.eye(3), np.zeros((3, 3))]), np.zeros((0, 6))):
        bps = [BeliefPropagator(a, b, gains, s.process_noise, c, impl=i) for i in ("c", "numpy")]
        for _ in range(4):
            l0 = rng.normal(size=(6, 6)) * 0.02
            v = np.diag(rng.uniform(1e-5, 1e-2, size=c.shape[0]))
            s0 = l0 @ l0.T
            got, ref = (bp.box(s0, v, 16.8) for bp in bps)
            _assert_same(got, ref)
            assert got[2]
            # Sigma stays available lazily (the box path does not form it)
            np.testing.assert_allclose(bps[0].last_sigma(), bps[1].propagate(s0, v),
                                       rtol=1e-12, atol=0)


@needs_c
@settings(max_examples=60, **HYP)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["indefinite", "nan", "inf",
                                                              "negdiag", "zero"]))
def test_fallback_flag_equals_numpy(seed, kind):
    """The kernel's flag (not finite, a diagonal < -1e-12, singular Y) is the numpy fast
    path's fallback condition; the values agree whenever neither falls back."""
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _random_system(rng, singular=False)
    n = a.shape[0]
    if kind == "indefinite":
        lam = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3)
        q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        s0 = q @ np.diag(lam) @ q.T
    elif kind == "nan":
        s0 = s0.copy()
        s0[rng.integers(n), rng.integers(n)] = np.nan
    elif kind == "inf":
        s0 = s0.copy()
        s0[0, 0] = np.inf
    elif kind == "negdiag":
        s0 = s0.copy()
        s0[n - 1, n - 1] = -1e-9
    else:
        s0 = np.zeros((n, n))
    bp_c = BeliefPropagator(a, b, gains, w, c, impl="c")
    bp_n = BeliefPropagator(a, b, gains, w, c, impl="numpy")
    if not bp_c._update_v(v):
        return  # no fast path for this system: both run the direct recursion
    bp_n._update_v(v)
    N, m = gains.shape[0], gains.shape[1]
    dx, du = np.empty((N + 1, n)), np.empty((N, m))
    ok_c = kernels.compiled.box_bounds(bp_c._qt, np.ascontiguousarray(s0), bp_c.gains, dx, du,
                                       4.0, N, n, m)
    with np.errstate(all="ignore"):  # the numpy reference on NaN/Inf input
        sig = bp_n._fast(s0)
    assert ok_c == (sig is not None)
    if ok_c:
        np.testing.assert_allclose(dx, box_bounds(sig, 4.0), rtol=1e-9,
                                   atol=1e-12 * max(1.0, float(np.abs(dx).max())))
    if kind in ("nan", "inf", "negdiag"):
        assert not ok_c


def _cov_cases(rng, count):
    """Covariances of every kind covariance_problem tells apart (sizes 1..9)."""
    for i in range(count):
        n, k = int(rng.integers(1, 10)), i % 9
        lo = rng.normal(size=(n, n)) * 10 ** rng.uniform(-6, 6)
        s = lo @ lo.T
        if k == 1:
            s[0, 0] = -abs(s[0, 0]) - 1e-3
        elif k == 2:
            s[0, -1] += 1e-6 * np.abs(s).max() + 1e-6
        elif k == 3:
            s = s - s.max() * 1.0001 * np.eye(n) * rng.uniform(0, 1)
        elif k == 4:
            s[rng.integers(n), rng.integers(n)] = np.nan
        elif k == 5:
            s = s * 1e300
        elif k == 6:
            s = np.zeros((n, n))
        elif k == 7:
            v = rng.normal(size=n)
            s = np.outer(v, v) * 10 ** rng.uniform(-9, 9)
        elif k == 8:
            s = ((s + s.T) / 2).astype(np.float32).astype(float)
        yield s


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("impl", [pytest.param("c", marks=needs_c), "numpy"])
def test_covariance_problem_equals_reference(impl):
    """The compiled check and the potrf path give the plain numpy statement's answer (and
    message) on every kind of bad covariance."""
    rng = np.random.default_rng(17)
    for s in _cov_cases(rng, 6000):
        assert covariance_problem(s, impl=impl) == _covariance_problem_reference(s)
    for s in (np.eye(3)[:, ::-1].T, np.eye(4, dtype=np.float32), np.zeros((0, 0))):
        if s.size:  # non-contiguous / float32: the numpy path
            assert covariance_problem(s, impl=impl) == _covariance_problem_reference(s)


@needs_c
def test_kernel_rejects_bad_buffers():
    bb = kernels.compiled.box_bounds
    n, m, N = 3, 1, 4
    qt, s0, g = np.zeros((N, 2 * n, 2 * n)), np.eye(n), np.zeros((N, m, n))
    dx, du = np.empty((N + 1, n)), np.empty((N, m))
    with pytest.raises(ValueError):
        bb(qt[:, :, :-1].copy(), s0, g, dx, du, 1.0, N, n, m)      # wrong size
    with pytest.raises(ValueError):
        bb(qt, s0.astype(np.float32), g, dx, du, 1.0, N, n, m)     # wrong dtype
    with pytest.raises((ValueError, BufferError)):
        bb(qt, s0[:, ::-1], g, dx, du, 1.0, N, n, m)               # not contiguous
    with pytest.raises((ValueError, TypeError, BufferError)):
        dx.flags.writeable = False
        bb(qt, s0, g, dx, du, 1.0, N, n, m)                         # read-only output
    with pytest.raises(TypeError):
        bb(qt, s0, g)
    cc = kernels.compiled.covariance_check
    with pytest.raises(ValueError):
        cc(np.zeros((2, 3)), 2, 1e-9, 1e-12)
    with pytest.raises(ValueError):
        cc(np.zeros((0, 0)), 0, 1e-9, 1e-12)
    with pytest.raises(ValueError):
        cc(np.eye(3, dtype=np.float32), 3, 1e-9, 1e-12)


def test_resolve_and_env(monkeypatch):
    assert kernels.resolve("numpy") == "numpy"
    with pytest.raises(ValueError):
        kernels.resolve("fortran")
    monkeypatch.setenv(kernels.ENV_VAR, "numpy")
    assert kernels.resolve("auto") == "numpy"
    assert kernels.why_not_compiled()
    with pytest.raises(ValueError):
        kernels.resolve("c")
    monkeypatch.delenv(kernels.ENV_VAR)
    assert kernels.resolve("auto") == ("c" if kernels.compiled is not None else "numpy")


def _fly(monkeypatch, impl, steps=250, **kw):
    """A seeded noisy 20 m waypoint flight of the product quadrotor; per-step results."""
    if impl == "numpy":
        monkeypatch.setenv(kernels.ENV_VAR, "numpy")
    else:
        monkeypatch.delenv(kernels.ENV_VAR, raising=False)
    model = quad_model()
    s = quad_settings(**kw)
    ctrl = RobustEPC(model, s)
    rng = np.random.default_rng(3)
    x = np.zeros(6)
    cov = np.diag([1e-4] * 3 + [4e-4] * 3)
    ref = np.tile(np.array([20.0, 0.0, -1.0, 0.0, 0.0, 0.0]), (s.horizon, 1))
    out = []
    for _ in range(steps):
        est = Estimate(x + rng.normal(size=6) * np.sqrt(np.diag(cov)), cov)
        res = ctrl.step(est, ref)
        out.append(res)
        x = ctrl.disc.predict(x, res.u_applied) + rng.normal(size=6) * 1e-4
    assert ctrl._belief.impl == impl
    return out


@needs_c
@pytest.mark.parametrize("tube", ["anchored", "monotone", "paper"])
def test_closed_loop_identical_for_both_implementations(monkeypatch, tube):
    a = _fly(monkeypatch, "c", tube=tube)
    b = _fly(monkeypatch, "numpy", tube=tube)
    assert [r.status for r in a] == [r.status for r in b]
    assert sum(r.hit for r in a) > 0
    for ra, rb in zip(a, b):
        np.testing.assert_allclose(ra.u_applied, rb.u_applied, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ra.delta_x, rb.delta_x, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(ra.delta_u, rb.delta_u, rtol=1e-10, atol=1e-14)
