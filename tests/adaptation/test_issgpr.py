"""ISSGPR: analytic references (batch ridge regression, GP variance) and robustness."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.adaptation import ISSGPR, ISSGPRSettings, SampleStatus

GRAMS = ("cholesky", "inverse")

pytestmark = pytest.mark.usefixtures("learner_impl")  # every test: C and numpy


def _learner(gram: str, n_freq: int = 50, d: int = 9, p: int = 3, seed: int = 0) -> ISSGPR:
    return ISSGPR(
        ISSGPRSettings(n_frequencies=n_freq, length_scales=(1.5,) * d, signal_std=0.5,
                       noise_std=0.1, seed=seed, gram_update=gram),
        d, p,
    )


def _batch_ridge(learner: ISSGPR, zeta: np.ndarray, rho: np.ndarray) -> np.ndarray:
    phi = np.array([learner.features(z) for z in zeta])  # (N, 2D)
    a = phi.T @ phi + learner.noise_var * np.eye(phi.shape[1])
    return np.linalg.solve(a, phi.T @ rho)


@pytest.mark.parametrize("n_freq", [50, 200])
@pytest.mark.parametrize("gram", GRAMS)
def test_incremental_weights_equal_batch_ridge(gram, n_freq):
    rng = np.random.default_rng(3)
    zeta = rng.standard_normal((1500, 9))
    rho = np.sin(zeta[:, :3]) + 0.05 * rng.standard_normal((1500, 3))
    learner = _learner(gram, n_freq=n_freq)
    for z, y in zip(zeta, rho):
        assert learner.update(z, y) is SampleStatus.ACCEPTED
    w_batch = _batch_ridge(learner, zeta, rho)
    np.testing.assert_allclose(learner.weights, w_batch, rtol=0, atol=1e-8)
    phi = np.array([learner.features(z) for z in zeta])
    gram_batch = phi.T @ phi + learner.noise_var * np.eye(phi.shape[1])
    np.testing.assert_allclose(learner.gram.matrix(), gram_batch, rtol=0, atol=1e-8)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(min_value=1, max_value=40),
    seed=st.integers(min_value=0, max_value=2**31 - 1),
    scale=st.floats(min_value=1e-3, max_value=1e2),
    gram=st.sampled_from(GRAMS),
)
def test_property_recursion_is_ridge_regression(n, seed, scale, gram):
    rng = np.random.default_rng(seed)
    zeta = scale * rng.standard_normal((n, 4))
    rho = rng.standard_normal((n, 2))
    learner = _learner(gram, n_freq=12, d=4, p=2, seed=seed % 1000)
    for z, y in zip(zeta, rho):
        learner.update(z, y)
    np.testing.assert_allclose(learner.weights, _batch_ridge(learner, zeta, rho), atol=1e-8)


@pytest.mark.parametrize("gram", GRAMS)
def test_predictive_variance_matches_batch_formula(gram):
    rng = np.random.default_rng(4)
    learner = _learner(gram, n_freq=30)
    zeta = rng.standard_normal((200, 9))
    for z in zeta:
        learner.update(z, np.zeros(3))
    phi = np.array([learner.features(z) for z in zeta])
    a_inv = np.linalg.inv(phi.T @ phi + learner.noise_var * np.eye(phi.shape[1]))
    q = rng.standard_normal(9)
    f = learner.features(q)
    expected = learner.noise_var * (1.0 + f @ a_inv @ f)
    assert learner.predict_variance(q) == pytest.approx(expected, rel=1e-9)
    # far from the data the variance returns to the prior sigma_n^2 + sigma^2 (~)
    assert learner.predict_variance(q) < learner.predict_variance(q + 50.0)


def test_features_approximate_the_squared_exponential_kernel():
    d = 3
    ls = (0.7, 1.3, 2.0)
    learner = ISSGPR(ISSGPRSettings(n_frequencies=1000, length_scales=ls, signal_std=1.0), d, 1)
    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rng.standard_normal(d), rng.standard_normal(d)
        k_true = np.exp(-0.5 * np.sum(((a - b) / np.array(ls)) ** 2))
        # Monte-Carlo error of the estimate ~ 1 / sqrt(2 D) = 0.022: 0.1 is 4.5 sigma
        assert learner.features(a) @ learner.features(b) == pytest.approx(k_true, abs=0.1)


def test_infinite_length_scale_ignores_that_input():
    learner = ISSGPR(ISSGPRSettings(n_frequencies=20, length_scales=(1.0, float("inf"))), 2, 1)
    np.testing.assert_array_equal(learner.features(np.array([0.3, -5.0])),
                                  learner.features(np.array([0.3, 7.0])))


@pytest.mark.parametrize("gram", GRAMS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_sample_is_rejected_without_touching_state(gram, bad):
    learner = _learner(gram, n_freq=10)
    rng = np.random.default_rng(6)
    for _ in range(20):
        learner.update(rng.standard_normal(9), rng.standard_normal(3))
    w0, g0 = learner.weights.copy(), learner.gram.matrix().copy()
    zeta = rng.standard_normal(9)
    zeta_bad = zeta.copy()
    zeta_bad[4] = bad
    rho_bad = np.array([0.0, bad, 0.0])
    assert learner.update(zeta_bad, np.zeros(3)) is SampleStatus.REJECTED_NONFINITE
    assert learner.update(zeta, rho_bad) is SampleStatus.REJECTED_NONFINITE
    np.testing.assert_array_equal(learner.weights, w0)
    np.testing.assert_array_equal(learner.gram.matrix(), g0)
    assert learner.n_samples == 20


@pytest.mark.parametrize("gram", GRAMS)
def test_reset_clear_forgets_and_same_seed_gives_same_model(gram):
    a, b = _learner(gram, n_freq=10), _learner(gram, n_freq=10)
    np.testing.assert_array_equal(a.frequencies, b.frequencies)
    rng = np.random.default_rng(7)
    z, y = rng.standard_normal(9), rng.standard_normal(3)
    a.update(z, y)
    a.reset(clear=False)
    assert np.any(a.predict(z) != 0.0)
    a.reset(clear=True)
    np.testing.assert_array_equal(a.predict(z), np.zeros(3))
    a.update(z, y)
    b.update(z, y)
    np.testing.assert_allclose(a.predict(z), b.predict(z), atol=1e-15)


def test_memory_is_fixed_by_the_settings():
    learner = _learner("inverse", n_freq=25)
    shapes = (learner.weights.shape, learner.gram.matrix().shape)
    rng = np.random.default_rng(8)
    for _ in range(300):
        learner.update(rng.standard_normal(9), rng.standard_normal(3))
    assert (learner.weights.shape, learner.gram.matrix().shape) == shapes == ((50, 3), (50, 50))
