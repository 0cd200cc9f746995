"""A horizontal circle in still air (fan_wind_circle without the fans): the residual the
learners see rotates with the velocity (drag of the vehicle's own motion) and with the thrust
vector (a thrust-gain error). Measured in SITL (docs/RESULTS.md, A4): the learned correction
matches the true residual lap after lap, and the cross-track error grows only because the
controller then shows its own bias on curves (no reference-acceleration feed-forward). This
loop pins the adaptation side: with the reference acceleration fed forward (as the test's
reference does) every learner cuts the unadapted error by more than half."""

from __future__ import annotations

import math

import numpy as np
import pytest

from repc_companion.adaptation import (
    AdaptationSettings,
    ISSGPRSettings,
    LWPRSettings,
    make_adaptation,
)
from repc_companion.control.constraints import Polytope
from repc_companion.control.correction import ModelCorrection
from repc_companion.control.robust_epc import Estimate, RobustEPC
from repc_companion.control.settings import EPCSettings
from repc_companion.vehicle import QUADROTOR_0_79KG
from repc_companion.vehicle.quadrotor import QuadrotorTranslationalLag

DT_S = 0.01
G_M_S2 = QUADROTOR_0_79KG.gravity_m_s2
LAG_S = 0.15                 # the daemon's attitude lag (config vehicle.attitude_lag_s)
DRAG_PER_S = 0.25 / 0.79     # the SITL quadrotor's drag coefficient over its mass
THRUST_GAIN = 1.043          # the SITL thrust is 4.3 % above the modelled one (measured)
RADIUS_M, SPEED_M_S = 1.5, 2.0
OMEGA_RAD_S = SPEED_M_S / RADIUS_M
LAPS = 3
INF = float("inf")
# the learners ignore the lag states (length scale inf), as config._lag_inputs arranges
STRATEGIES = {
    "observer": AdaptationSettings(kind="observer"),
    "lwpr": AdaptationSettings(kind="lwpr", lwpr=LWPRSettings(
        length_scales=(0.4,) * 6 + (INF,) * 3 + (1.5,) * 3)),
    "issgpr": AdaptationSettings(kind="issgpr", issgpr=ISSGPRSettings(
        n_frequencies=64, length_scales=(2.0,) * 6 + (INF,) * 3 + (2.0,) * 3)),
}


def circle(t_s: np.ndarray) -> np.ndarray:
    """[p, v, a] (K, 9) of the reference circle (counter-clockwise seen from above)."""
    th = OMEGA_RAD_S * t_s
    c, s = np.cos(th), np.sin(th)
    w, r = OMEGA_RAD_S, RADIUS_M
    return np.c_[r * c, r * s, np.full_like(c, -1.2), -r * w * s, r * w * c, 0 * c,
                 -r * w * w * c, -r * w * w * s, 0 * c]


def true_residual(x: np.ndarray) -> np.ndarray:
    """The acceleration (3,) the nominal lag model misses: thrust-gain error and drag."""
    return (THRUST_GAIN - 1.0) * x[6:9] - DRAG_PER_S * x[3:6]


def plant_step(x: np.ndarray, u: np.ndarray, substeps: int = 10) -> np.ndarray:
    """p_dot = v, v_dot = a + g e_z + residual, a_dot = (u - a) / LAG_S (Euler substeps)."""
    h = DT_S / substeps
    x = x.copy()
    for _ in range(substeps):
        acc = x[6:9] + true_residual(x)
        acc[2] += G_M_S2
        x[0:3] += h * x[3:6] + 0.5 * h * h * acc
        x[3:6] += h * acc
        x[6:9] += h * (u - x[6:9]) / LAG_S
    return x


def settings() -> EPCSettings:
    g_in, lim_in = QUADROTOR_0_79KG.input_constraint_rows()
    sc = Polytope.box(9, {i: (-2.3, 2.3) for i in (3, 4, 5)})
    return EPCSettings(9, 3, sc, Polytope(g_in, lim_in), q=[10.0] * 3 + [1.0] * 3 + [0.0] * 3,
                       r=0.5, horizon=25, dt_s=DT_S, terminal="dare", process_noise=1e-6,
                       alpha=0.05, meas_noise=1e-4)


def fly(adaptation: AdaptationSettings | None) -> dict:
    """LAPS laps from the reference's start with the reference acceleration fed forward (the
    lag states' reference and the input the cost does not penalize: a_ref + u_c). Returns the
    last lap's RMS tracking error and the RMS error of the learned disturbance."""
    model = QuadrotorTranslationalLag(QUADROTOR_0_79KG, lag_s=LAG_S)
    s = settings()
    ctrl = RobustEPC(model, s)
    adapt = make_adaptation(adaptation or AdaptationSettings(kind="none"), model, DT_S)
    hover = np.array([0.0, 0.0, -G_M_S2])
    x = circle(np.zeros(1))[0]
    x[6:9] = (circle(np.zeros(1))[0, 6:9] + hover) / THRUST_GAIN
    cov = np.diag([1e-6] * 3 + [1e-5] * 3 + [1e-4] * 3)
    rng = np.random.default_rng(0)
    u_prev, x_prev = x[6:9].copy(), None
    steps = round(LAPS * 2 * math.pi / OMEGA_RAD_S / DT_S)
    err, d_err, d_true = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    for k in range(steps):
        x_meas = x + rng.normal(0.0, [5e-4] * 3 + [2e-3] * 3 + [1e-3] * 3)
        if x_prev is not None:
            adapt.observe(x_meas, u_prev, x_prev)
        corr = adapt.correction(x_meas, u_prev)
        ref = circle(DT_S * np.arange(k + 1, k + 1 + s.horizon))
        ref[:, 6:9] += hover + corr.u_comp
        a_ff = ref[0, 6:9] - hover - corr.u_comp
        res = ctrl.step(Estimate(x_meas, cov), ref,
                        ModelCorrection(corr.rho_hat, corr.u_comp + a_ff))
        err[k] = np.linalg.norm(x[:3] - circle(np.array([k * DT_S]))[0, :3])
        d_true[k] = np.linalg.norm(true_residual(x)[:2])
        d_err[k] = np.linalg.norm((-corr.u_comp - true_residual(x))[:2])
        x_prev, u_prev = x_meas, res.u_applied
        x = plant_step(x, res.u_applied)
    last = slice(steps - steps // LAPS, steps)
    rms = lambda a: float(np.sqrt(np.mean(a[last] ** 2)))  # noqa: E731
    return {"tracking_rms_m": rms(err), "d_err_rms": rms(d_err), "d_true_rms": rms(d_true)}


@pytest.fixture(scope="module")
def unadapted() -> dict:
    return fly(None)


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_learners_follow_the_rotating_residual_and_cut_the_circle_error(name, unadapted):
    out = fly(STRATEGIES[name])
    # the residual is 0.6-0.7 m/s^2 here; the learned one within a quarter of it in lap 3
    assert out["d_true_rms"] > 0.5
    assert out["d_err_rms"] < 0.25 * out["d_true_rms"], out
    assert out["tracking_rms_m"] < 0.5 * unadapted["tracking_rms_m"], (out, unadapted)
