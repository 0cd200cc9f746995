"""The compiled learner kernels equal the numpy reference implementations.

Same statuses, same fields, same statistics and predictions (to 1e-10 relative) over seeded
streams and hypothesis cases; bad input rejected without any state change. Skipped when the
extension is not built (the numpy implementation then runs everywhere).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.adaptation import (
    ISSGPR,
    LWPR,
    AdaptationSettings,
    ISSGPRSettings,
    LWPRSettings,
    SampleStatus,
    kernels,
    make_learner,
)
from repc_companion.bench.adaptation import _stream

pytestmark = pytest.mark.skipif(bool(kernels.why_not_compiled()),
                                reason=f"compiled kernels: {kernels.why_not_compiled()}")

RTOL = 1e-10


def _close(a, b, rtol=RTOL):
    """|a - b| <= rtol * max|b| (relative to the array's scale), elementwise."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    assert np.max(np.abs(a - b), initial=0.0) <= rtol * scale, np.max(np.abs(a - b)) / scale


def _p_full(learner: ISSGPR) -> np.ndarray:
    """The learner's P = G^-1 (s, s), whichever representation it keeps."""
    if learner.impl == "c":
        return learner.gram.inverse()
    return np.linalg.inv(learner.gram.matrix())


def _issgpr_pair(cfg: ISSGPRSettings, d: int, p: int) -> tuple[ISSGPR, ISSGPR]:
    c, ref = ISSGPR(cfg, d, p, impl="c"), ISSGPR(cfg, d, p, impl="numpy")
    assert (c.impl, ref.impl) == ("c", "numpy")
    return c, ref


def _feed_both(a, b, zeta, rho):
    for z, y in zip(zeta, rho):
        sa, sb = a.update(z, y), b.update(z, y)
        assert sa is sb


@pytest.mark.parametrize("n_freq", [7, 200])
def test_issgpr_c_equals_numpy_on_the_bench_stream(n_freq):
    zeta, rho = _stream(1500, seed=3)
    c, ref = _issgpr_pair(ISSGPRSettings(n_frequencies=n_freq), 9, 3)
    _feed_both(c, ref, zeta, rho)
    assert c.n_samples == ref.n_samples == 1500
    _close(c.weights, ref.weights)
    _close(_p_full(c), _p_full(ref))
    for z in zeta[::97]:
        _close(c.predict(z), ref.predict(z))
        assert c.predict_variance(z) == pytest.approx(ref.predict_variance(z), rel=RTOL)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 60), seed=st.integers(0, 2**31 - 1), scale=st.floats(1e-2, 1e1),
       d=st.integers(1, 6), p=st.integers(1, 4), n_freq=st.integers(1, 13))
def test_property_issgpr_c_equals_numpy(n, seed, scale, d, p, n_freq):
    rng = np.random.default_rng(seed)
    zeta, rho = scale * rng.standard_normal((n, d)), rng.standard_normal((n, p))
    cfg = ISSGPRSettings(n_frequencies=n_freq, length_scales=(1.3,) * d, signal_std=0.7,
                         noise_std=0.2, seed=seed % 1000)
    c, ref = _issgpr_pair(cfg, d, p)
    _feed_both(c, ref, zeta, rho)
    _close(c.weights, ref.weights)
    _close(c.predict(zeta[-1]), ref.predict(zeta[-1]))


def _issgpr_state(learner: ISSGPR) -> tuple:
    g = learner.gram
    return (learner.weights.copy(), g.packed.copy(), g.pending_v.copy(), g.pending_c.copy(),
            learner.n_samples)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_issgpr_c_rejects_nonfinite_without_any_state_change(bad):
    rng = np.random.default_rng(4)
    c = ISSGPR(ISSGPRSettings(n_frequencies=20), 9, 3, impl="c")
    for _ in range(10):
        c.update(rng.standard_normal(9), 0.01 * rng.standard_normal(3))
    before = _issgpr_state(c)
    z_bad = rng.standard_normal(9)
    z_bad[2] = bad
    assert c.update(z_bad, np.zeros(3)) is SampleStatus.REJECTED_NONFINITE
    assert c.update(np.zeros(9), np.array([0.0, 0.0, bad])) is SampleStatus.REJECTED_NONFINITE
    for x, y in zip(_issgpr_state(c), before):
        np.testing.assert_array_equal(x, y)


def test_issgpr_c_accepts_any_float_sequence_and_checks_lengths():
    c, ref = _issgpr_pair(ISSGPRSettings(n_frequencies=10, length_scales=(1.0,) * 3), 3, 2)
    wide = np.arange(12.0).reshape(3, 4) / 10.0
    for z, y in (([0.1, 0.2, 0.3], (1, 2)), (wide[:, 1], np.array([1, 2], dtype=np.int32)),
                 (np.array([0.5, 0.4, 0.3], dtype=np.float32), [0.0, 1.0])):
        assert c.update(z, y) is ref.update(np.asarray(z, float), np.asarray(y, float))
    _close(c.weights, ref.weights)
    with pytest.raises(ValueError, match="zeta must have 3 values"):
        c.update(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match="rho must have 2 values"):
        c.update(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="zeta must have 3 values"):
        c.predict(np.zeros(2))


def test_issgpr_cholesky_and_forced_numpy_run_numpy(monkeypatch):
    assert ISSGPR(ISSGPRSettings(gram_update="cholesky"), 9, 3).impl == "numpy"
    with pytest.raises(ValueError, match="impl='c' is not available"):
        ISSGPR(ISSGPRSettings(gram_update="cholesky"), 9, 3, impl="c")
    monkeypatch.setenv(kernels.ENV_VAR, "numpy")
    assert make_learner(AdaptationSettings(kind="lwpr"), 9, 0.01).impl == "numpy"
    with pytest.raises(ValueError, match="impl must be one of"):
        LWPR(LWPRSettings(), 9, 3, impl="fortran")


def _lwpr_pair(cfg: LWPRSettings, d: int, p: int) -> tuple[LWPR, LWPR]:
    c, ref = LWPR(cfg, d, p, impl="c"), LWPR(cfg, d, p, impl="numpy")
    assert (c.impl, ref.impl) == ("c", "numpy")
    return c, ref


def _assert_same_lwpr(c: LWPR, ref: LWPR) -> None:
    counters = ("n_fields", "n_samples", "n_refused_fields", "n_replaced_fields")
    assert [getattr(c, a) for a in counters] == [getattr(ref, a) for a in counters]
    n = ref.n_fields
    np.testing.assert_array_equal(c.centres, ref.centres)  # centres are samples: exact
    np.testing.assert_array_equal(c._last_used, ref._last_used)
    _close(c._c_sq[:n], ref._c_sq[:n])
    _close(c._stats[:n], ref._stats[:n])
    _close(c._offset[:n], ref._offset[:n])
    _close(c._slope[:n], ref._slope[:n])


@pytest.mark.parametrize("when_full", ["replace_least_recent", "refuse"])
def test_lwpr_c_equals_numpy_on_the_bench_stream_past_the_cap(when_full):
    zeta, rho = _stream(2500, seed=7)
    cfg = LWPRSettings(length_scales=(0.15,) * 6 + (0.8,) * 3, max_fields=40,
                       when_full=when_full)
    c, ref = _lwpr_pair(cfg, 9, 3)
    _feed_both(c, ref, zeta, rho)
    assert ref.n_fields == 40 and ref.n_replaced_fields + ref.n_refused_fields > 0
    _assert_same_lwpr(c, ref)
    for z in zeta[::53]:
        _close(c.predict(z), ref.predict(z))


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 80), seed=st.integers(0, 2**31 - 1), scale=st.floats(0.05, 5.0),
       d=st.integers(1, 5), p=st.integers(1, 3), n_proj=st.integers(1, 3),
       max_fields=st.integers(1, 12), max_updates=st.integers(1, 5),
       max_predict=st.integers(1, 6), forgetting=st.sampled_from([1.0, 0.999, 0.95]),
       when_full=st.sampled_from(["replace_least_recent", "refuse"]))
def test_property_lwpr_c_equals_numpy(n, seed, scale, d, p, n_proj, max_fields, max_updates,
                                      max_predict, forgetting, when_full):
    rng = np.random.default_rng(seed)
    zeta = rng.uniform(-2.0, 2.0, (n, d))
    rho = np.sin(zeta[:, :1] * 1.7) + 0.1 * rng.standard_normal((n, p))
    cfg = LWPRSettings(length_scales=(scale,) * d, n_projections=n_proj, max_fields=max_fields,
                       max_updates_per_step=max_updates, max_predict_fields=max_predict,
                       forgetting=forgetting, when_full=when_full)
    c, ref = _lwpr_pair(cfg, d, p)
    _feed_both(c, ref, zeta, rho)
    _assert_same_lwpr(c, ref)
    for z in zeta[:: max(1, n // 5)]:
        _close(c.predict(z), ref.predict(z))


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e308])
def test_lwpr_c_rejects_nonfinite_without_any_state_change(bad):
    rng = np.random.default_rng(8)
    cfg = LWPRSettings(length_scales=(1.0,) * 3)
    c, ref = _lwpr_pair(cfg, 3, 2)
    _feed_both(c, ref, rng.standard_normal((30, 3)), rng.standard_normal((30, 2)))
    before = [a.copy() for a in (c._stats, c._c, c._offset, c._slope, c._last_used, c._counts)]
    z_bad = np.array([0.0, bad, bad])  # 1e308 + 1e308 overflows: the numpy rule rejects it too
    for args in ((z_bad, np.zeros(2)), (np.zeros(3), np.array([bad, bad]))):
        with np.errstate(over="ignore"):
            assert c.update(*args) is ref.update(*args) is SampleStatus.REJECTED_NONFINITE
    for x, y in zip((c._stats, c._c, c._offset, c._slope, c._last_used, c._counts), before):
        np.testing.assert_array_equal(x, y)
    with np.errstate(over="ignore"):
        np.testing.assert_array_equal(c.predict(z_bad), ref.predict(z_bad))
    np.testing.assert_array_equal(c.predict(z_bad), np.zeros(2))


def test_lwpr_c_reset_and_memory_are_shared_with_the_object():
    cfg = dataclasses.replace(LWPRSettings(), max_fields=5)
    c = LWPR(cfg, 9, 3, impl="c")
    rng = np.random.default_rng(9)
    for z in 3.0 * rng.standard_normal((50, 9)):
        c.update(z, 0.01 * z[:3])
    assert c.n_fields == 5 and c.n_replaced_fields > 0 and c._stats.shape[0] == 5
    c.reset(clear=True)
    assert (c.n_fields, c.n_samples) == (0, 0)
    np.testing.assert_array_equal(c.predict(np.zeros(9)), np.zeros(3))
    assert c.update(np.zeros(9), np.ones(3) * 0.01) is SampleStatus.ACCEPTED
    assert c.n_fields == 1
