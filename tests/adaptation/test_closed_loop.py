"""Closed loops: the quadrotor translational model under Robust EPC with a constant crosswind
and a hover-throttle error (issue 3 acceptance, paper sect. 3.2.1 / Fig. 8)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from repc_companion.adaptation import (
    AdaptationSettings,
    ISSGPRSettings,
    LWPRSettings,
    SampleStatus,
    make_adaptation,
)
from repc_companion.control.constraints import Polytope
from repc_companion.control.robust_epc import Estimate, RobustEPC
from repc_companion.control.settings import EPCSettings
from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslational
from repc_companion.vehicle.quadrotor import QuadrotorTranslationalLag

DT_S = 0.01
G_M_S2 = QUADROTOR_0_79KG.gravity_m_s2
WIND_NED_M_S = np.array([0.0, 6.0, 0.0])  # 6 m/s crosswind (east), orthogonal to the path
DRAG_PER_S = 0.25  # air-relative linear drag: 1.5 m/s^2 at rest in the 6 m/s wind
THRUST_GAIN = 0.9  # the true thrust is 10 % below the modelled one (wrong hover throttle)
DURATION_S = 24.0
TAIL_S = 6.0  # the steady-state offset is the mean error over the last TAIL_S seconds
OFFSET_FRACTION = 0.1  # adapted offset must be below this fraction of the unadapted one


def plant_step(x: np.ndarray, u: np.ndarray, lag_s: float | None = None,
               substeps: int = 10) -> np.ndarray:
    """True dynamics (Euler substeps): p_dot = v, v_dot = 0.9 a + g e_z + k (v_wind - v).

    ``a`` is the commanded thrust acceleration u, or with ``lag_s`` the lag state x[6:9]
    (a_dot = (u - a) / lag_s, the thrust-lag model's extra states).
    """
    h = DT_S / substeps
    x = x.copy()
    for _ in range(substeps):
        a = u if lag_s is None else x[6:9].copy()
        acc = THRUST_GAIN * a + DRAG_PER_S * (WIND_NED_M_S - x[3:6])
        acc[2] += G_M_S2
        x[0:3] += h * x[3:6] + 0.5 * h * h * acc
        x[3:6] += h * acc
        if lag_s is not None:
            x[6:9] += h * (u - x[6:9]) / lag_s
    return x


def reference(t0_s: float, horizon: int) -> np.ndarray:
    """r_1..r_N: back and forth along north, +-1.8 m (the paper's 3.6 m laps), at 1.5 m up."""
    t = t0_s + DT_S * np.arange(1, horizon + 1)
    w = 0.5
    ref = np.zeros((horizon, 6))
    ref[:, 0] = 1.8 * np.sin(w * t)
    ref[:, 2] = -1.5
    ref[:, 3] = 1.8 * w * np.cos(w * t)
    return ref


def epc_settings(n: int = 6) -> EPCSettings:
    """Velocity box and the vehicle's input box; n = 9 adds unweighted lag states."""
    g_in, lim_in = QUADROTOR_0_79KG.input_constraint_rows()
    vmax = 2.0
    sc = Polytope.box(n, {3: (-vmax, vmax), 4: (-vmax, vmax), 5: (-vmax, vmax)})
    q = [10.0, 10.0, 10.0, 1.0, 1.0, 1.0] + [0.0] * (n - 6)
    return EPCSettings(n, 3, sc, Polytope(g_in, lim_in), q=q, r=0.1, horizon=25, dt_s=DT_S,
                       process_noise=1e-6, alpha=0.05, meas_noise=1e-4)


STRATEGIES = {
    "observer": AdaptationSettings(kind="observer"),
    "lwpr": AdaptationSettings(kind="lwpr"),
    # D = 64 keeps this pure-Python loop quick (the D = 200 default is timed by the bench).
    "issgpr": AdaptationSettings(kind="issgpr", issgpr=ISSGPRSettings(n_frequencies=64)),
}


def fly(adaptation: AdaptationSettings | None, seed: int = 0,
        observe_after_step: bool = False, lag_s: float | None = None,
        terminal: str = "stage", lag_ref: str = "compensated") -> dict:
    """Fly DURATION_S; return the mean tail error (east, down) and adaptation statistics.

    ``observe_after_step``: learn from the last transition only after the controller has
    decided (the learner update off the control path; the correction is one sample older).
    ``lag_s``: plant and controller model with the thrust lag (QuadrotorTranslationalLag).
    ``terminal``: the controller's terminal weight ("stage": Q, or "dare", the daemon's).
    ``lag_ref``: reference of the lag states, "compensated" (u* + u_c, as the daemon's
    ControlCycle) or "hover" (u* only).
    """
    if lag_s is None:
        model = QuadrotorTranslational(QUADROTOR_0_79KG)
    else:
        model = QuadrotorTranslationalLag(QUADROTOR_0_79KG, lag_s=lag_s)
    n = model.n
    settings = dataclasses.replace(epc_settings(n), terminal=terminal)
    ctrl = RobustEPC(model, settings)
    adapt = make_adaptation(adaptation or AdaptationSettings(kind="none"), model, DT_S)
    rng = np.random.default_rng(seed)
    cov = np.diag([1e-4] * 3 + [4e-4] * 3 + [1e-4] * (n - 6))
    x = np.zeros(n)
    x[2], x[3] = -1.5, 0.9
    u_prev = model.nominal_input(x)
    x[6:] = u_prev[: n - 6]  # lag states (if any) at hover
    x_prev = None
    steps = int(DURATION_S / DT_S)
    tail = int(TAIL_S / DT_S)
    err = np.zeros((steps, 6))
    statuses = []
    for k in range(steps):
        x_meas = x + rng.normal(0.0, [3e-3] * 3 + [5e-3] * 3 + [1e-3] * (n - 6))  # estimator
        if x_prev is not None and not observe_after_step:
            statuses.append(adapt.observe(x_meas, u_prev, x_prev))
        corr = adapt.correction(x_meas, u_prev)
        ref = reference(k * DT_S, settings.horizon)
        if n > 6:  # lag states: the thrust acceleration that holds the reference
            u_eq = model.nominal_input(x) + (corr.u_comp if lag_ref == "compensated" else 0.0)
            ref = np.hstack([ref, np.tile(u_eq, (settings.horizon, 1))])
        res = ctrl.step(Estimate(x_meas, cov), ref, corr)
        if x_prev is not None and observe_after_step:
            statuses.append(adapt.observe(x_meas, u_prev, x_prev))
        assert np.all(np.isfinite(res.u_applied))
        err[k] = x[:6] - reference((k - 1) * DT_S, 1)[0]
        x_prev, u_prev = x_meas, res.u_applied
        x = plant_step(x, res.u_applied, lag_s)
        assert np.all(np.abs(x[0:3]) < 20.0), "diverged"
    return {
        "offset_east_m": float(np.mean(err[-tail:, 1])),
        "offset_down_m": float(np.mean(err[-tail:, 2])),
        "rms_east_m": float(np.sqrt(np.mean(err[-tail:, 1] ** 2))),
        "statuses": statuses,
        "adapt": adapt,
    }


@pytest.fixture(scope="module")
def unadapted() -> dict:
    return fly(None)


def test_unadapted_controller_shows_the_offset(unadapted):
    # the wind pushes east (+), the weak thrust lets it sink (+down): a clear steady offset
    assert unadapted["offset_east_m"] > 0.05
    assert unadapted["offset_down_m"] > 0.05


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_each_strategy_removes_the_steady_state_offset(name, unadapted):
    out = fly(STRATEGIES[name])
    assert abs(out["offset_east_m"]) < OFFSET_FRACTION * unadapted["offset_east_m"], out
    assert abs(out["offset_down_m"]) < OFFSET_FRACTION * unadapted["offset_down_m"], out
    accepted = sum(s is SampleStatus.ACCEPTED for s in out["statuses"])
    assert accepted > 0.99 * len(out["statuses"])


def test_learning_after_the_command_is_sent_works_as_well(unadapted):
    """The update can leave the control path (only predict precedes ctrl.step)."""
    out = fly(STRATEGIES["lwpr"], observe_after_step=True)
    assert abs(out["offset_east_m"]) < OFFSET_FRACTION * unadapted["offset_east_m"], out
    assert abs(out["offset_down_m"]) < OFFSET_FRACTION * unadapted["offset_down_m"], out


LAG_S = 0.1
LAG_LWPR = AdaptationSettings(  # the lag states are not learner inputs (length scale inf)
    kind="lwpr", lwpr=LWPRSettings(length_scales=(0.4,) * 6 + (float("inf"),) * 3 + (1.5,) * 3)
)


@pytest.fixture(scope="module")
def unadapted_lag() -> dict:
    return fly(None, lag_s=LAG_S)


@pytest.mark.parametrize("adaptation", [AdaptationSettings(kind="observer"), LAG_LWPR],
                         ids=["observer", "lwpr"])
def test_thrust_lag_model_removes_the_offset(adaptation, unadapted_lag):
    """n = 9 (thrust lag 0.1 s): the disturbance is mapped past the lag states (E_d, not
    B_d, whose use diverged here)."""
    unadapted = unadapted_lag
    assert unadapted["offset_east_m"] > 0.05 and unadapted["offset_down_m"] > 0.05
    out = fly(adaptation, lag_s=LAG_S)
    assert abs(out["offset_east_m"]) < OFFSET_FRACTION * unadapted["offset_east_m"], out
    assert abs(out["offset_down_m"]) < OFFSET_FRACTION * unadapted["offset_down_m"], out


@pytest.mark.parametrize("lag_ref", ["compensated", "hover"])
def test_dare_terminal_needs_the_compensated_lag_reference(lag_ref):
    """The daemon's terminal weight is the DARE solution, which weights the lag states. Their
    reference must be the compensated equilibrium u* + u_c (ControlCycle._reference): with
    hover only, the terminal cost fights the compensation and a steady offset of ~13 % of the
    unadapted one remains (what the SITL crosswind campaign showed)."""
    unadapted = fly(None, lag_s=LAG_S, terminal="dare")
    assert unadapted["offset_east_m"] > 0.05
    out = fly(AdaptationSettings(kind="observer"), lag_s=LAG_S, terminal="dare",
              lag_ref=lag_ref)
    ratio = abs(out["offset_east_m"]) / unadapted["offset_east_m"]
    if lag_ref == "compensated":
        assert ratio < OFFSET_FRACTION, out
    else:
        assert ratio > OFFSET_FRACTION, out
