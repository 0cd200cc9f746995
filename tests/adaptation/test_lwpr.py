"""LWPR: an independent scalar reference of the incremental PLS, field placement, bounds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from repc_companion.adaptation import LWPR, LWPRSettings, SampleStatus

pytestmark = pytest.mark.usefixtures("learner_impl")  # every test: C and numpy


class ReferencePLSField:
    """One receptive field, one output: the incremental PLS of Vijayakumar et al. (2005), loops.

    Independent of the vectorized implementation: plain per-sample recursion and the PLS
    prediction chain (no cached linear model).
    """

    def __init__(self, d: int, n_proj: int, lam: float, ridge: float) -> None:
        self.lam, self.ridge, self.R = lam, ridge, n_proj
        self.W, self.x0, self.b0 = 0.0, np.zeros(d), 0.0
        self.u = [np.zeros(d) for _ in range(n_proj)]
        self.ss, self.sr = [0.0] * n_proj, [0.0] * n_proj
        self.sz = [np.zeros(d) for _ in range(n_proj)]

    def update(self, x: np.ndarray, y: float, w: float) -> None:
        lam = self.lam
        w_new = lam * self.W + w
        self.x0 = (lam * self.W * self.x0 + w * x) / w_new
        self.b0 = (lam * self.W * self.b0 + w * y) / w_new
        self.W = w_new
        z, res = x - self.x0, y - self.b0
        for r in range(self.R):
            self.u[r] = lam * self.u[r] + w * z * res
            nrm = np.linalg.norm(self.u[r])
            s = z @ self.u[r] / nrm if nrm > 0 else 0.0
            self.ss[r] = lam * self.ss[r] + w * s * s
            self.sr[r] = lam * self.sr[r] + w * s * res
            self.sz[r] = lam * self.sz[r] + w * z * s
            beta, p = self.sr[r] / (self.ss[r] + self.ridge), self.sz[r] / (self.ss[r] + self.ridge)
            z = z - s * p
            res = res - s * beta

    def predict(self, x: np.ndarray) -> float:
        z, y = x - self.x0, self.b0
        for r in range(self.R):
            nrm = np.linalg.norm(self.u[r])
            s = z @ self.u[r] / nrm if nrm > 0 else 0.0
            y += s * self.sr[r] / (self.ss[r] + self.ridge)
            z = z - s * self.sz[r] / (self.ss[r] + self.ridge)
        return y


@pytest.mark.parametrize("n_proj", [1, 2, 3])
def test_single_field_matches_scalar_reference_pls(n_proj):
    rng = np.random.default_rng(11)
    d, p = 4, 2
    cfg = LWPRSettings(length_scales=(1.0,) * d, w_gen=1e-6, forgetting=0.995,
                       n_projections=n_proj, max_updates_per_step=1, max_predict_fields=1,
                       w_prune_min=1e-7, pls_ridge=1e-2)
    lwpr = LWPR(cfg, d, p)
    refs = [ReferencePLSField(d, n_proj, cfg.forgetting, cfg.pls_ridge) for _ in range(p)]
    a = rng.standard_normal((p, d))
    x = 0.5 * rng.standard_normal((400, d))
    y = x @ a.T + 0.3 * np.sin(2 * x[:, :p]) + 0.01 * rng.standard_normal((400, p))
    for xi, yi in zip(x, y):
        assert lwpr.update(xi, yi) is SampleStatus.ACCEPTED
        w = np.exp(-0.5 * np.sum((xi - x[0]) ** 2))  # the one field sits at the first sample
        for i in range(p):
            refs[i].update(xi, yi[i], w)
    assert lwpr.n_fields == 1
    for q in 0.5 * rng.standard_normal((20, d)):
        expected = np.array([ref.predict(q) for ref in refs])
        np.testing.assert_allclose(lwpr.predict(q), expected, rtol=1e-9, atol=1e-12)


def test_linear_target_is_learned_with_few_fields():
    rng = np.random.default_rng(12)
    lwpr = LWPR(LWPRSettings(length_scales=(1.0, 1.0, 1.0)), 3, 1)
    a = np.array([0.3, -0.2, 0.5])
    x = rng.uniform(-1.0, 1.0, (3000, 3))
    for xi in x:
        lwpr.update(xi, np.array([a @ xi + 0.1]))
    q = rng.uniform(-0.8, 0.8, (200, 3))
    pred = np.array([lwpr.predict(qi)[0] for qi in q])
    truth = q @ a + 0.1
    assert np.mean((pred - truth) ** 2) / truth.var() < 0.01


def test_fields_are_created_only_where_data_is():
    rng = np.random.default_rng(13)
    lwpr = LWPR(LWPRSettings(length_scales=(0.5, 0.5)), 2, 1)
    cluster = np.array([1.0, -2.0]) + 0.2 * rng.standard_normal((2000, 2))
    for xi in cluster:
        lwpr.update(xi, np.array([1.0]))
    assert 1 <= lwpr.n_fields <= 6
    # every centre is one of the samples, and the centres stay inside the cluster
    dist = np.linalg.norm(lwpr.centres[:, None, :] - cluster[None, :, :], axis=2)
    assert np.all(dist.min(axis=1) < 1e-12)
    # far from the data no field is activated: the prediction is zero (nothing known)
    np.testing.assert_array_equal(lwpr.predict(np.array([5.0, 5.0])), [0.0])
    assert lwpr.predict(np.array([1.0, -2.0]))[0] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("when_full", ["refuse", "replace_least_recent"])
def test_field_cap_is_never_exceeded(when_full):
    rng = np.random.default_rng(14)
    cfg = LWPRSettings(length_scales=(0.1, 0.1, 0.1), max_fields=25, when_full=when_full)
    lwpr = LWPR(cfg, 3, 2)
    stats_shape = lwpr._stats.shape
    for xi in rng.uniform(-3, 3, (2000, 3)):
        status = lwpr.update(xi, np.array([xi[0], xi[1]]))
        assert status is SampleStatus.ACCEPTED
        assert lwpr.n_fields <= 25
    assert lwpr.n_fields == 25
    if when_full == "refuse":
        assert lwpr.n_refused_fields > 0 and lwpr.n_replaced_fields == 0
    else:
        assert lwpr.n_replaced_fields > 0 and lwpr.n_refused_fields == 0
    assert lwpr._stats.shape == stats_shape  # preallocated: memory fixed by the settings


def test_at_the_cap_the_least_recent_fields_move_to_the_new_region():
    rng = np.random.default_rng(17)
    cfg = LWPRSettings(length_scales=(0.3, 0.3), max_fields=8)
    lwpr = LWPR(cfg, 2, 1)
    for xi in rng.uniform(-1.0, 1.0, (3000, 2)):  # fills the cap around the origin
        lwpr.update(xi, np.array([0.5]))
    assert lwpr.n_fields == 8
    far = np.array([6.0, 6.0])
    for xi in far + 0.1 * rng.standard_normal((500, 2)):  # a new region
        lwpr.update(xi, np.array([-1.0]))
    assert lwpr.n_replaced_fields > 0
    assert lwpr.predict(far)[0] == pytest.approx(-1.0, abs=1e-3)
    assert np.min(np.linalg.norm(lwpr.centres - far, axis=1)) < 0.5
    refusing = LWPR(dataclasses.replace(cfg, when_full="refuse"), 2, 1)
    for xi in rng.uniform(-1.0, 1.0, (3000, 2)):
        refusing.update(xi, np.array([0.5]))
    for xi in far + 0.1 * rng.standard_normal((500, 2)):
        refusing.update(xi, np.array([-1.0]))
    np.testing.assert_array_equal(refusing.predict(far), [0.0])  # nothing learned there


def test_forgetting_tracks_a_changed_target():
    lwpr = LWPR(LWPRSettings(length_scales=(1.0,), forgetting=0.99), 1, 1)
    rng = np.random.default_rng(15)
    for target in (1.0, 2.0):
        for xi in 0.1 * rng.standard_normal(1000):
            lwpr.update(np.array([xi]), np.array([target]))
    assert lwpr.predict(np.array([0.0]))[0] == pytest.approx(2.0, abs=0.02)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_sample_is_rejected_without_touching_state(bad):
    rng = np.random.default_rng(16)
    lwpr = LWPR(LWPRSettings(length_scales=(1.0,) * 3), 3, 2)
    for xi in rng.standard_normal((50, 3)):
        lwpr.update(xi, xi[:2])
    before = (lwpr._stats.copy(), lwpr._slope.copy(), lwpr.n_fields)
    assert lwpr.update(np.array([0.0, bad, 0.0]), np.zeros(2)) is SampleStatus.REJECTED_NONFINITE
    assert lwpr.update(np.zeros(3), np.array([bad, 0.0])) is SampleStatus.REJECTED_NONFINITE
    np.testing.assert_array_equal(lwpr._stats, before[0])
    np.testing.assert_array_equal(lwpr._slope, before[1])
    assert lwpr.n_fields == before[2]
    assert np.all(np.isfinite(lwpr.predict(np.zeros(3))))
    np.testing.assert_array_equal(lwpr.predict(np.array([np.nan, 0.0, 0.0])), np.zeros(2))


@settings(max_examples=30, deadline=None)
@given(
    samples=arrays(np.float64, (40, 4),
                   elements=st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)),
    scale=st.floats(min_value=1e-3, max_value=1e2),
)
def test_property_any_finite_stream_keeps_the_learner_finite_and_bounded(samples, scale):
    lwpr = LWPR(LWPRSettings(length_scales=(scale,) * 3, max_fields=10), 3, 1)
    for row in samples:
        status = lwpr.update(row[:3], row[3:])
        assert status in (SampleStatus.ACCEPTED, SampleStatus.REJECTED_NUMERICS)
        assert lwpr.n_fields <= 10
        assert np.all(np.isfinite(lwpr.predict(row[:3])))


def test_reset_clear_removes_every_field():
    lwpr = LWPR(LWPRSettings(length_scales=(1.0,)), 1, 1)
    lwpr.update(np.array([0.0]), np.array([1.0]))
    lwpr.reset(clear=False)
    assert lwpr.n_fields == 1
    lwpr.reset(clear=True)
    assert lwpr.n_fields == 0
    np.testing.assert_array_equal(lwpr.predict(np.array([0.0])), [0.0])
