"""The compiled box bounds (``control/_tube_kernel.c``) == the numpy path (eqs. 3, 7, 8).

The whole control suite runs on the compiled kernel by default; run it with
``REPC_CONTROL_KERNELS=numpy`` for the numpy path (both are run before a commit). Here: the
compiled direct recursion against numpy's (``tube.propagate_belief``, the reference) and the
numpy fast path on seeded random systems whose C is a row selection, hypothesis cases, a V
that changes every call, the fallback flag, bad arguments, and one closed loop flown with
each. A C that is not a selection keeps the numpy path.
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

from ._ctl import belief_recursion_ld, double_integrator_ab, quad_model, quad_settings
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


def _selection_system(rng, singular):
    """``_random_system`` with C = I[sel], sel a random subset (any order) of the states."""
    a, b, gains, w, _c, _v, s0 = _random_system(rng, singular=singular)
    n = a.shape[0]
    p = int(rng.integers(0, n + 1))
    sel = rng.permutation(n)[:p]
    lv = rng.normal(size=(p, p))
    return a, b, gains, w, np.eye(n)[sel], lv @ lv.T + 1e-3 * np.eye(p), s0


def _reference(a, b, gains, w, c, s0, v, level):
    """Eqs. 7-8 of numpy's direct recursion (the reference)."""
    sig = propagate_belief(a, b, gains, s0, w, c, v)
    return box_bounds(sig, level), diag_bounds(input_variances(gains, sig), level)


def _reference_ld(a, b, gains, w, c, s0, v, level):
    """Eqs. 3, 7, 8 in long double: a yardstick for both float64 implementations."""
    sig = belief_recursion_ld(a, b, gains, w, c, s0, v)
    g = np.asarray(gains, dtype=np.longdouble)
    dx = [np.sqrt(np.maximum(np.diag(sk), 0) * level) for sk in sig]
    du = [np.sqrt(np.maximum(np.diag(g[k] @ sig[k] @ g[k].T), 0) * level)
          for k in range(g.shape[0])]
    return (np.array(dx, dtype=float), np.array(du, dtype=float).reshape(g.shape[0], -1))


def _assert_close(got, ref, tol=1e-10):
    for x, y in zip(got[:2], ref[:2]):
        assert x.shape == y.shape
        assert _rel(x, y) <= tol, _rel(x, y)


def _check(a, b, gains, w, c, s0, v, level):
    """The compiled box is as accurate as numpy's direct recursion (the reference): against
    a long-double computation its error is within 1e-10, or within 20x numpy's own on the
    ill-conditioned systems where numpy's exceeds that too (3000 seeded systems: median
    error 1.2e-15 against numpy's 1.0e-15; of the 661 off by > 1e-12, both alike, C's error
    is 0.09-18x numpy's and larger in 67)."""
    bp = BeliefPropagator(a, b, gains, w, c, impl="c")
    assert bp.compiled
    got = bp.box(s0, v, level)
    assert got[2]                                      # the kernel took it
    truth = _reference_ld(a, b, gains, w, c, s0, v, level)
    ref = _reference(a, b, gains, w, c, s0, v, level)
    for x, y, t in zip(got[:2], ref, truth):
        err_c, err_np = _rel(x, t), _rel(y, t)
        assert err_c <= max(1e-10, 20 * err_np), (err_c, err_np)
    return got


@needs_c
@pytest.mark.parametrize("seed", range(40))
def test_c_equals_numpy_seeded_random_systems(seed):
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _selection_system(rng, singular=bool(seed % 4 == 3))
    _check(a, b, gains, w, c, s0, v, float(rng.uniform(0.5, 30.0)))


@needs_c
@settings(max_examples=80, **HYP)
@given(seed=st.integers(0, 2**32 - 1), singular=st.booleans(),
       scale=st.sampled_from([1.0, 1e-3, 1e2]))
def test_c_equals_numpy_hypothesis(seed, singular, scale):
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _selection_system(rng, singular=singular)
    _check(a, b, gains, w, c, s0 * scale, v, 9.2)


@needs_c
@pytest.mark.parametrize("seed", range(10))
def test_general_measurement_matrix_keeps_the_numpy_path(seed):
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _random_system(rng, singular=False)
    if c.shape[0] == 0:
        c, v = rng.normal(size=(1, a.shape[0])), np.eye(1)
    bp = BeliefPropagator(a, b, gains, w, c, impl="c")
    assert not bp.compiled                       # a dense C is not a row selection
    got = bp.box(s0, v, 4.0)
    _assert_close(got, _reference(a, b, gains, w, c, s0, v, 4.0), 1e-8)


@needs_c
def test_c_equals_numpy_product_settings():
    """The product quadrotor (double integrator per axis, N = 25), all measurement layouts,
    a new V every call."""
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
            assert got[2] and ref[2]
            _assert_close(got, _reference(a, b, gains, s.process_noise, c, s0, v, 16.8))
            _assert_close(got, ref, 1e-9)
            # Sigma stays available lazily (the box path does not form it)
            np.testing.assert_allclose(bps[0].last_sigma(), bps[1].propagate(s0, v),
                                       rtol=1e-12, atol=0)


def _refused(a, b, gains, w, sel, v, s0):
    """Why numpy's direct recursion says the kernel must refuse (None: it must not): a
    non-finite entry or a diagonal < -1e-12 in some Sigma_k, or an L_k = P_k[sel, sel] + V
    that is not positive definite (within 1e-9 of its largest eigenvalue: too close to call)."""
    s = 0.5 * (s0 + s0.T)
    for k in range(gains.shape[0] + 1):
        if not np.isfinite(s).all():
            return "not finite"
        if np.diag(s).min() < -1e-12:
            return "negative diagonal"
        if k == gains.shape[0]:
            return None
        acl = a - b @ gains[k]
        p = acl @ s @ acl.T + w
        ell = p[np.ix_(sel, sel)] + v
        if sel.size:
            ev = np.linalg.eigvalsh(0.5 * (ell + ell.T))
            if ev.min() <= 1e-9 * max(1.0, abs(ev).max()):
                return "L not positive definite"
            pct = p[:, sel]
            s = p - pct @ np.linalg.solve(ell, pct.T)
        else:
            s = p
        s = 0.5 * (s + s.T)
    return None


@needs_c
@settings(max_examples=60, **HYP)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["indefinite", "nan", "inf",
                                                              "negdiag", "zero", "v_negative"]))
def test_fallback_flag_equals_numpy(seed, kind):
    """The kernel refuses (and the caller runs numpy) exactly when numpy's recursion shows a
    non-finite or negative-diagonal Sigma_k or an L_k that is not positive definite; the
    values agree whenever it accepts."""
    rng = np.random.default_rng(seed)
    a, b, gains, w, c, v, s0 = _selection_system(rng, singular=False)
    n, (N, m) = a.shape[0], gains.shape[:2]
    sel = np.argmax(c, axis=1).astype(np.int64) if c.shape[0] else np.zeros(0, np.int64)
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
    elif kind == "zero":
        s0 = np.zeros((n, n))
    elif sel.size:
        v = -np.eye(sel.size) * 10.0 ** rng.uniform(-3, 3)     # an impossible V
    acl = np.ascontiguousarray(a[None] - np.einsum("ij,kjl->kil", b, gains))
    dx, du = np.empty((N + 1, n)), np.empty((N, m))
    ok = kernels.compiled.box_bounds(acl, np.ascontiguousarray(w), sel,
                                     np.ascontiguousarray(v), np.ascontiguousarray(s0),
                                     np.ascontiguousarray(gains), dx, du, 4.0, N, n, m,
                                     sel.size)
    with np.errstate(all="ignore"):  # the numpy reference on NaN/Inf input
        why = _refused(a, b, gains, w, sel, v, s0)
        if ok:
            ref = _reference(a, b, gains, w, c, s0, v, 4.0)
    if kind in ("nan", "inf", "negdiag"):
        assert not ok
    if why is None:
        assert ok
    if ok:
        _assert_close((dx, du), ref, 1e-8)
    elif why is None:
        raise AssertionError("refused a case numpy's recursion takes")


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
    n, m, N, p = 3, 1, 4, 2
    acl, w, s0, g = np.zeros((N, n, n)), np.eye(n), np.eye(n), np.zeros((N, m, n))
    sel, v = np.array([0, 2], dtype=np.int64), np.eye(p)
    dx, du = np.empty((N + 1, n)), np.empty((N, m))
    assert bb(acl, w, sel, v, s0, g, dx, du, 1.0, N, n, m, p)
    with pytest.raises(ValueError):
        bb(acl[:, :, :-1].copy(), w, sel, v, s0, g, dx, du, 1.0, N, n, m, p)   # wrong size
    with pytest.raises(ValueError):
        bb(acl, w, sel, v, s0.astype(np.float32), g, dx, du, 1.0, N, n, m, p)  # wrong dtype
    with pytest.raises(ValueError):
        bb(acl, w, sel.astype(float), v, s0, g, dx, du, 1.0, N, n, m, p)       # sel not int
    with pytest.raises(ValueError):
        bb(acl, w, np.array([0, 3]), v, s0, g, dx, du, 1.0, N, n, m, p)        # sel range
    with pytest.raises(ValueError):
        bb(acl, w, sel, v, s0, g, dx, du, 1.0, N, n, m, n + 1)                 # p > n
    with pytest.raises((ValueError, BufferError)):
        bb(acl, w, sel, v, s0[:, ::-1], g, dx, du, 1.0, N, n, m, p)            # not contiguous
    with pytest.raises((ValueError, TypeError, BufferError)):
        dx.flags.writeable = False
        bb(acl, w, sel, v, s0, g, dx, du, 1.0, N, n, m, p)                      # read-only out
    with pytest.raises(TypeError):
        bb(acl, w, sel)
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


def _fly(monkeypatch, impl, steps=250, vary_v=False, **kw):
    """A seeded noisy 20 m waypoint flight of the product quadrotor; per-step results.
    ``vary_v``: a new measurement noise V every step (as a real autopilot reports)."""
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
    v_rng = np.random.default_rng(4)
    for _ in range(steps):
        meas = s.meas_noise * (1.0 + 0.2 * v_rng.uniform()) if vary_v else None
        est = Estimate(x + rng.normal(size=6) * np.sqrt(np.diag(cov)), cov, meas_cov=meas)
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


@needs_c
def test_closed_loop_with_a_new_v_every_step_runs_the_compiled_hit_path(monkeypatch):
    """A V that changes every cycle (a real autopilot's covariance) still goes through the
    compiled hit path, cycle after cycle, and flies as the numpy step does."""
    a = _fly(monkeypatch, "c", vary_v=True)
    b = _fly(monkeypatch, "numpy", vary_v=True)
    assert [r.status for r in a] == [r.status for r in b]
    compiled = sum("hit_path_us" in r.timings_us for r in a)
    assert compiled > 0.8 * sum(r.hit for r in a) > 0, compiled
    for ra, rb in zip(a, b):
        np.testing.assert_allclose(ra.u_applied, rb.u_applied, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ra.delta_x, rb.delta_x, rtol=1e-10, atol=1e-14)
