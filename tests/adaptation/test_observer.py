"""L1-style Luenberger observer: analytic error poles, step convergence, stable gain range,
and its closed loop with the low-pass filter on a linear plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from repc_companion.adaptation import (
    AdaptationSettings,
    LuenbergerObserver,
    ObserverSettings,
    SampleStatus,
    make_adaptation,
)
from repc_companion.adaptation.observer import discrete_parameters, observer_poles
from repc_companion.control.lqr import dare_gain

DT_S = 0.01
# Step convergence stated for the default settings (gain 30 1/s, tau 0.02 s): the estimate is
# within 2 % of a step residual after OBSERVER_SETTLE_S, the low-pass-filtered output (2 Hz)
# after FILTERED_SETTLE_S.
OBSERVER_SETTLE_S = 0.15
FILTERED_SETTLE_S = 0.45
GAIN_RANGE_PER_S = (1.0, 10.0, 30.0, 100.0, 200.0, 300.0)  # the configured range at 100 Hz


def test_error_dynamics_match_the_analytic_poles():
    cfg = ObserverSettings(gain_per_s=40.0, predictor_time_constant_s=0.03)
    obs = LuenbergerObserver(cfg, 0, 1, DT_S)
    g, a = obs.gain, obs.pole
    assert a == pytest.approx(math.exp(-DT_S / 0.03))
    rho = np.array([0.7])
    obs.update(None, rho)
    hist = []
    for _ in range(60):
        obs.update(None, rho)
        hist.append(obs.rho_hat[0] - rho[0])
    # the error sequence is a combination of poles^k: its decay rate is the spectral radius
    radius = np.max(np.abs(observer_poles(g, a)))
    rate = (abs(hist[-1]) / abs(hist[-21])) ** (1 / 20)
    assert rate == pytest.approx(radius, rel=0.05)
    # the 2x2 error matrix of the docstring has exactly these eigenvalues
    m = np.array([[a, 1.0], [-g * a, 1.0 - g]])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(m)),
                               np.sort_complex(observer_poles(g, a)), atol=1e-12)


def test_step_disturbance_converges_within_the_stated_time():
    adapt = make_adaptation(AdaptationSettings(kind="observer", learned_outputs=(1,)), None,
                            DT_S, predictor=lambda x, u: x, e_d=np.array([[0.0], [DT_S]]))
    step = 0.02  # residual per period (a 2 m/s^2 acceleration step on the velocity row)
    x = np.zeros(2)
    obs_settle = filt_settle = None
    for k in range(100):
        x_next = x + np.array([0.0, step])
        assert adapt.observe(x_next, np.zeros(1), x) is SampleStatus.ACCEPTED
        corr = adapt.correction(x_next, np.zeros(1))
        t = (k + 1) * DT_S
        if obs_settle is None and abs(adapt.learner.rho_hat[0] - step) < 0.02 * step:
            obs_settle = t
        if filt_settle is None and abs(corr.rho_hat[1] - step) < 0.02 * step:
            filt_settle = t
        x = x_next
    assert obs_settle is not None and obs_settle <= OBSERVER_SETTLE_S
    assert filt_settle is not None and filt_settle <= FILTERED_SETTLE_S
    # an input disturbance: u_c cancels the 2 m/s^2
    assert corr.u_comp[0] == pytest.approx(-2.0, rel=0.02)


@pytest.mark.parametrize("tau", [0.0, 0.02, 0.1])
def test_stable_range_is_exactly_the_jury_bound(tau):
    a = math.exp(-DT_S / tau) if tau > 0 else 0.0
    g_max = 2.0 * (1.0 + a)
    inside = ObserverSettings(gain_per_s=0.98 * g_max / DT_S, predictor_time_constant_s=tau)
    assert np.max(np.abs(observer_poles(*discrete_parameters(inside, DT_S)))) < 1.0
    outside = ObserverSettings(gain_per_s=1.02 * g_max / DT_S, predictor_time_constant_s=tau)
    g_out = 1.02 * g_max
    assert np.max(np.abs(observer_poles(g_out, a))) > 1.0
    with pytest.raises(ValueError, match=r"observer\.gain_per_s"):
        discrete_parameters(outside, DT_S)


def _linear_plant_loop(gain_per_s: float, cutoff_hz: float, steps: int = 1500):
    """Double integrator with an input-gain error (0.8) and drag (0.5 1/s) the model lacks,
    LQR state feedback with disturbance compensation u = u_c - K x, step disturbance 1 m/s^2."""
    a = np.array([[1.0, DT_S], [0.0, 1.0]])
    b = np.array([[0.5 * DT_S**2], [DT_S]])
    k_lqr, _ = dare_gain(a, b, np.diag([10.0, 1.0]), np.array([[0.1]]))
    adapt = make_adaptation(
        AdaptationSettings(kind="observer", learned_outputs=(1,), lowpass_cutoff_hz=cutoff_hz,
                           observer=ObserverSettings(gain_per_s=gain_per_s)),
        None, DT_S, predictor=lambda x, u: a @ x + b @ u, e_d=b)
    x = np.array([0.5, 0.0])
    x_prev = u_prev = None
    hist = np.zeros(steps)
    for k in range(steps):
        if x_prev is not None:
            adapt.observe(x, u_prev, x_prev)
        corr = adapt.correction(x, np.zeros(1) if u_prev is None else u_prev)
        u = corr.u_comp - k_lqr @ x
        acc = 0.8 * u[0] - 0.5 * x[1] + 1.0  # true plant
        x_prev, u_prev = x, u
        x = np.array([x[0] + DT_S * x[1] + 0.5 * DT_S**2 * acc, x[1] + DT_S * acc])
        hist[k] = x[0]
    return hist


@pytest.mark.parametrize("gain_per_s", GAIN_RANGE_PER_S)
@pytest.mark.parametrize("cutoff_hz", [0.5, 10.0])
def test_closed_loop_with_filter_is_stable_and_removes_the_offset(gain_per_s, cutoff_hz):
    hist = _linear_plant_loop(gain_per_s, cutoff_hz)
    assert np.all(np.isfinite(hist)) and np.max(np.abs(hist)) < 5.0
    tail = hist[-200:]
    assert np.max(np.abs(tail)) < 1e-3  # converged to the reference, no offset, no ringing


def test_unadapted_linear_loop_has_the_offset():
    # the same loop with a tiny gain (barely adapting over 15 s): the offset is still there
    hist = _linear_plant_loop(1e-3, 2.0)
    assert abs(hist[-1]) > 0.05


def test_reset_reanchors_or_clears():
    obs = LuenbergerObserver(ObserverSettings(), 0, 2, DT_S)
    for _ in range(50):
        obs.update(None, np.array([0.1, -0.1]))
    est = obs.rho_hat.copy()
    obs.reset(clear=False)
    np.testing.assert_array_equal(obs.rho_hat, est)
    np.testing.assert_array_equal(obs.error, 0.0)
    obs.reset(clear=True)
    np.testing.assert_array_equal(obs.rho_hat, 0.0)
