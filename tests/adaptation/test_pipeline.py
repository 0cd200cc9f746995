"""The per-cycle pipeline: residuals against the nominal model, bad input, filter, mapping."""

from __future__ import annotations

import numpy as np
import pytest

from repc_companion.adaptation import (
    AdaptationSettings,
    ISSGPRSettings,
    LowPassFilter,
    SampleStatus,
    make_adaptation,
)
from repc_companion.adaptation.lowpass import lowpass_coefficient
from repc_companion.control.discretize import Discretizer
from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslational
from repc_companion.vehicle.quadrotor import QuadrotorTranslationalLag

DT_S = 0.01
KINDS = ("observer", "lwpr", "issgpr")


@pytest.fixture(scope="module")
def model():
    return QuadrotorTranslational(QUADROTOR_0_79KG)


def _adapt(model, kind, **kw):
    if kind == "issgpr":  # small D: these tests are about the pipeline, not the learner
        kw["issgpr"] = ISSGPRSettings(n_frequencies=40)
    return make_adaptation(AdaptationSettings(kind=kind, **kw), model, DT_S)


def test_residual_is_taken_against_the_nominal_prediction(model):
    adapt = _adapt(model, "observer")
    disc = Discretizer(model, DT_S)
    x_prev = np.array([0.1, 0.2, -1.0, 0.3, -0.2, 0.1])
    u_prev = np.array([0.5, -0.3, -9.5])
    d = np.array([0.4, -1.2, 0.8])  # unmodelled acceleration
    x_k = disc.predict(x_prev, u_prev + d)
    assert adapt.observe(x_k, u_prev, x_prev) is SampleStatus.ACCEPTED
    np.testing.assert_allclose(adapt.last_residual, DT_S * d, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_input_disturbance_is_learned_and_mapped_to_b_d_and_minus_d(model, kind):
    adapt = _adapt(model, kind)
    disc = Discretizer(model, DT_S)
    b_d = disc.linearize(np.zeros(6), model.nominal_input(np.zeros(6))).B
    rng = np.random.default_rng(21)
    d = np.array([0.5, 1.5, 1.0])  # constant wind + weak thrust (m/s^2)
    x = np.array([0.0, 0.0, -1.5, 0.0, 0.0, 0.0])
    u = model.nominal_input(x)
    for _ in range(600):  # hover jitter
        u_k = u + 0.1 * rng.standard_normal(3)
        x_next = disc.predict(x, u_k + d)
        adapt.observe(x_next, u_k, x)
        corr = adapt.correction(x_next, u_k)
        x = x_next
        x[3:6] *= 0.5  # keep it near hover
    np.testing.assert_allclose(corr.u_comp, -d, atol=0.05)
    np.testing.assert_allclose(corr.rho_hat, b_d @ -corr.u_comp, atol=1e-12)


def test_residual_mapping_keeps_only_the_learned_rows(model):
    adapt = _adapt(model, "observer", mapping="residual", learned_outputs=(3, 4, 5))
    for _ in range(400):
        adapt.learner.update(None, np.array([0.01, 0.0, -0.02]))
        corr = adapt.correction(np.zeros(6), model.nominal_input(np.zeros(6)))
    np.testing.assert_allclose(corr.rho_hat, [0, 0, 0, 0.01, 0.0, -0.02], atol=1e-9)
    np.testing.assert_allclose(corr.u_comp, [-1.0, 0.0, 2.0], atol=1e-3)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "where, value",
    [("x_k", np.nan), ("x_prev", np.inf), ("u_prev", -np.inf), ("x_k", 1e9), ("x_prev", 1e9)],
)
def test_bad_samples_are_rejected_without_touching_the_learner(model, kind, where, value):
    adapt = _adapt(model, kind)
    disc = Discretizer(model, DT_S)
    rng = np.random.default_rng(22)
    x = np.zeros(6)
    for _ in range(30):
        u = model.nominal_input(x) + 0.1 * rng.standard_normal(3)
        x_next = disc.predict(x, u + 0.5)
        adapt.observe(x_next, u, x)
        adapt.correction(x_next, u)
        x = x_next
    zeta_q = np.concatenate([x, u])
    before = adapt.learner.predict(zeta_q).copy()
    filt = adapt.filter.y.copy()
    args = {"x_k": disc.predict(x, u).copy(), "u_prev": u.copy(), "x_prev": x.copy()}
    args[where][1 if where == "u_prev" else 4] = value
    status = adapt.observe(args["x_k"], args["u_prev"], args["x_prev"])
    expected = (SampleStatus.REJECTED_OUTLIER if np.isfinite(value)
                else SampleStatus.REJECTED_NONFINITE)
    assert status is expected
    np.testing.assert_array_equal(adapt.learner.predict(zeta_q), before)
    np.testing.assert_array_equal(adapt.filter.y, filt)
    assert adapt.counts[expected] == 1


@pytest.mark.parametrize("kind", KINDS)
def test_correction_is_always_finite_and_bounded(model, kind):
    adapt = _adapt(model, kind, max_abs_residual=0.05)
    for x in (np.full(6, np.nan), np.full(6, 1e300), np.zeros(6)):
        corr = adapt.correction(x, np.array([0.0, 0.0, -9.8]))
        assert corr.is_finite()
        assert np.all(np.abs(corr.rho_hat[3:]) <= 0.05 + 1e-15)
    assert adapt.observe(np.zeros(5), np.zeros(3), np.zeros(6)) is SampleStatus.REJECTED_SHAPE


def _learned(model, adapt, steps: int, d_m_s2: float):
    """``steps`` cycles from hover with an unmodelled ``d_m_s2`` on every axis, each
    observed and corrected as the daemon does; (x, u, the last correction)."""
    disc = Discretizer(model, DT_S)
    x, u = np.zeros(6), model.nominal_input(np.zeros(6))
    corr = None
    for _ in range(steps):
        x_next = disc.predict(x, u + d_m_s2)
        adapt.observe(x_next, u, x)
        corr = adapt.correction(x_next, u)
        x = x_next
    return x, u, corr


@pytest.mark.parametrize("kind", KINDS)
def test_look_ahead_is_the_next_correction_without_stepping_the_filter(model, kind):
    """look_ahead leaves the filter as it was; commit of its state is the step correction
    would have taken (bit for bit); without a learner there is nothing to commit."""
    adapt = _adapt(model, kind)
    x, u, _corr = _learned(model, adapt, 30, 0.5)
    before = adapt.filter.y.copy()
    ahead, y = adapt.look_ahead(x, u)
    np.testing.assert_array_equal(adapt.filter.y, before)     # not stepped
    stepped = adapt.correction(x, u)                          # what the cycle would compute
    np.testing.assert_array_equal(ahead.rho_hat, stepped.rho_hat)
    np.testing.assert_array_equal(ahead.u_comp, stepped.u_comp)
    after = adapt.filter.y.copy()
    adapt.filter.load(before)
    adapt.commit(y)
    np.testing.assert_array_equal(adapt.filter.y, after)
    none = _adapt(model, "none")
    corr, y = none.look_ahead(x, u)
    assert y is None and not corr.u_comp.any()
    none.commit(y)


def test_kind_none_learns_nothing(model):
    adapt = _adapt(model, "none")
    assert not adapt.enabled
    assert adapt.observe(np.zeros(6), np.zeros(3), np.zeros(6)) is SampleStatus.DISABLED
    corr = adapt.correction(np.zeros(6), np.zeros(3))
    np.testing.assert_array_equal(corr.rho_hat, np.zeros(6))
    np.testing.assert_array_equal(corr.u_comp, np.zeros(3))


@pytest.mark.parametrize("kind", KINDS)
def test_reset_hook(model, kind):
    adapt = _adapt(model, kind)
    x, u, corr = _learned(model, adapt, 100, 1.0)
    adapt.reset(clear=False)  # re-anchor: the learned correction survives
    assert np.allclose(adapt.correction(x, u).u_comp, corr.u_comp, atol=0.05)
    adapt.reset(clear=True)  # forget: restart from zero
    np.testing.assert_array_equal(adapt.filter.y, 0.0)
    np.testing.assert_array_equal(adapt.correction(x, u).u_comp, np.zeros(3))


def test_lowpass_step_response_is_first_order():
    f = LowPassFilter(2, cutoff_hz=3.0, dt_s=DT_S)
    a = lowpass_coefficient(3.0, DT_S)
    for k in range(1, 50):
        y = f.step(np.array([1.0, -2.0]))
        np.testing.assert_allclose(y, np.array([1.0, -2.0]) * (1.0 - (1.0 - a) ** k), atol=1e-14)
    # the time constant is 1 / (2 pi f_c): 63 % after tau
    g = LowPassFilter(1, cutoff_hz=1.0, dt_s=1e-4)
    for _ in range(round(1.0 / (2 * np.pi) / 1e-4)):
        out = g.step(np.array([1.0]))
    assert out[0] == pytest.approx(1.0 - np.exp(-1.0), abs=1e-3)


def test_disturbance_matrix_can_follow_a_relinearization(model):
    adapt = _adapt(model, "observer")
    for _ in range(300):
        adapt.learner.update(None, np.array([0.0, 0.02, 0.0]))
        corr = adapt.correction(np.zeros(6), np.zeros(3))
    assert corr.u_comp[1] == pytest.approx(-2.0, rel=1e-3)  # B_v = dt I
    adapt.set_disturbance_matrix(2.0 * adapt.e_d)  # twice the effect per unit d
    corr = adapt.correction(np.zeros(6), np.zeros(3))
    assert corr.u_comp[1] == pytest.approx(-1.0, rel=1e-3)
    with pytest.raises(ValueError, match="e_d"):
        adapt.set_disturbance_matrix(np.zeros((6, 2)))


def test_diagnostics_are_plain_data(model):
    import json

    adapt = _adapt(model, "lwpr")
    x, u = np.zeros(6), model.nominal_input(np.zeros(6))
    adapt.observe(x, u, x)
    adapt.observe(np.full(6, np.nan), u, x)
    adapt.correction(x, u)
    diag = json.loads(json.dumps(adapt.diagnostics()))
    assert diag["kind"] == "lwpr" and diag["fields"] == 1
    assert diag["impl"] == adapt.learner.impl in ("c", "numpy")
    assert diag["counts"] == {"accepted": 1, "rejected_nonfinite": 1}
    assert len(diag["filtered"]) == 3


def test_lag_model_maps_the_disturbance_past_the_actuator_states():
    """With the thrust lag the input reaches the velocity only through the lag states: the
    learned acceleration must still come out as d (u_c = -d), not (2 lag / dt) d."""
    lag_model = QuadrotorTranslationalLag(QUADROTOR_0_79KG, lag_s=0.1)
    adapt = make_adaptation(AdaptationSettings(kind="observer"), lag_model, DT_S)
    disc = Discretizer(lag_model, DT_S)
    d = np.array([0.0, 1.5, 1.0])  # acceleration disturbance on the velocity rows (m/s^2)
    x = np.zeros(9)
    u = lag_model.nominal_input(x)
    x[6:9] = u  # lag state at hover
    for _ in range(300):
        x_next = disc.predict(x, u)
        x_next[0:3] += 0.5 * DT_S**2 * d
        x_next[3:6] += DT_S * d
        adapt.observe(x_next, u, x)
        corr = adapt.correction(x_next, u)
        x = x_next
    np.testing.assert_allclose(corr.u_comp, -d, rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(corr.rho_hat[3:6], DT_S * d, rtol=2e-3, atol=1e-9)
    np.testing.assert_array_equal(corr.rho_hat[6:9], 0.0)  # nothing injected into the lag
    # and without actuator states E_d is exactly the discrete B
    plain = QuadrotorTranslational(QUADROTOR_0_79KG)
    b_d = Discretizer(plain, DT_S).linearize(np.zeros(6), plain.nominal_input(np.zeros(6))).B
    np.testing.assert_allclose(make_adaptation(AdaptationSettings(), plain, DT_S).e_d, b_d,
                               atol=1e-15)
