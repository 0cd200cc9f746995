"""Estimator honesty: Monte-Carlo NEES of the reported [p, v] mean/covariance against truth
stays inside two-sided 99% chi-square bounds, in low- and high-noise regions and on VO."""

import numpy as np
import pytest
from repc_sim.scenario import load_scenario
from repc_sim.world import World
from scipy.stats import chi2

RUNS = 12
SAMPLE_STEPS = range(200, 301, 25)  # 2.0 .. 3.0 s after takeoff started, 0.25 s apart


def _nees_run(scn, seed: int, pos_ned_m, takeoff_alt_m: float):
    initial = scn.initial.model_copy(update={"pos_ned_m": list(pos_ned_m)})
    w = World(scn.model_copy(update={"initial": initial}), "px4", seed)
    ap = w.autopilot
    ap.params["MIS_TAKEOFF_ALT"] = takeoff_alt_m
    w.step()
    assert ap.arm(w.t_s, True, False, 0.0) == 0
    assert ap.takeoff(w.t_s) == 0
    nees, sig = [], []
    for k in range(1, SAMPLE_STEPS[-1] + 1):
        w.step()
        if k in SAMPLE_STEPS:
            est = np.concatenate([w.estimator.pos_ned_m, w.estimator.vel_ned_m_s])
            true = np.concatenate([w.body.pos_ned_m, w.body.vel_ned_m_s])
            e = est - true
            cov = w.estimator.cov_pv
            nees.append(float(e @ np.linalg.solve(cov, e)))
            sig.append(np.sqrt(cov[0, 0]))
    assert not w.body.landed
    return nees, float(np.mean(sig)), w


def _campaign(name, pos, alt):
    scn = load_scenario(name)
    all_nees, sigmas, worlds = [], [], []
    for seed in range(RUNS):
        n, s, w = _nees_run(scn, 100 + seed, pos, alt)
        all_nees += n
        sigmas.append(s)
        worlds.append(w)
    return np.array(all_nees), float(np.mean(sigmas)), worlds


def _assert_chi2(nees: np.ndarray, dof: int = 6):
    n = nees.size
    lo, hi = chi2.ppf(0.005, dof * n) / n, chi2.ppf(0.995, dof * n) / n
    assert lo < nees.mean() < hi, f"mean NEES {nees.mean():.3f} outside [{lo:.3f}, {hi:.3f}]"


@pytest.fixture(scope="module")
def noisy_and_quiet():
    # linear_noise: sigma 0.03 m injected while |y| < 0.5 m.
    high = _campaign("linear_noise", (0.0, 0.0, 0.0), 1.0)
    low = _campaign("linear_noise", (0.0, 1.5, 0.0), 1.0)
    return high, low


def test_nees_in_high_noise_region(noisy_and_quiet):
    (nees, _, worlds), _ = noisy_and_quiet
    assert all(abs(w.pos_sigma_in_force_m - np.hypot(0.03, 0.002)) < 1e-12 for w in worlds)
    _assert_chi2(nees)


def test_nees_in_low_noise_region(noisy_and_quiet):
    _, (nees, _, worlds) = noisy_and_quiet
    assert all(w.pos_sigma_in_force_m == pytest.approx(0.002) for w in worlds)
    _assert_chi2(nees)


def test_reported_covariance_grows_in_the_noisy_region(noisy_and_quiet):
    (_, sig_high, _), (_, sig_low, _) = noisy_and_quiet
    assert sig_high > 4.0 * sig_low


def test_nees_with_visual_odometry_at_altitude():
    nees, _, worlds = _campaign("hexarotor_vo", (0.0, 0.0, 0.0), 2.5)
    _assert_chi2(nees)
    # VO quality drops and its variance grows with altitude (sect. 3.4)
    w = worlds[0]
    assert w.last_meas.quality < 100
    vo = w.source
    sp_low, sv_low = vo.sigmas(np.array([0.0, 0.0, -0.5]), np.zeros(3))
    sp_high, sv_high = vo.sigmas(np.array([0.0, 0.0, -3.0]), np.array([2.0, 0.0, 0.0]))
    assert sp_high[0] > sp_low[0] and sv_high[0] > sv_low[0] and sv_high[0] > sv_high[1]


@pytest.mark.parametrize("name", ["linear_noise", "hexarotor_vo"])
def test_nees_while_flying(name):
    """Moving at ~1.5 m/s across |y| < 0.5 m (linear_noise: the measurement variance switches
    under the filter) or on VO whose noise grows with speed (hexarotor_vo): the pooled NEES
    stays consistent."""
    import math

    from repc_sim.position_control import attitude_from_accel

    scn = load_scenario(name)
    nees, inside = [], 0
    for seed in range(RUNS):
        w = World(scn, "px4", 300 + seed)
        ap = w.autopilot
        hover = w.vehicle.hover_throttle()
        for k in range(500):
            t = w.t_s
            if k == 1:
                ap.arm(t, True, False, 0.0)
            if k == 110:
                assert ap.request_mode(t, 6, 0) == 0
            y_ref, vy_ref = (-1.8, 0.0) if t < 2.5 else (min(-1.8 + 1.5 * (t - 2.5), 1.8), 1.5)
            pr, vr = np.array([0.0, y_ref, -1.0]), np.array([0.0, vy_ref, 0.0])
            acc = 4.0 * (pr - w.estimator.pos_ned_m) + 3.0 * (vr - w.estimator.vel_ned_m_s)
            q, thr = attitude_from_accel(acc, 0.0, hover, math.radians(30))
            ap.on_setpoint(t, 7, q, (0, 0, 0), thr if k > 110 else 0.0)
            w.step()
            if k >= 260 and k % 20 == 0:
                e = np.concatenate(
                    [
                        w.estimator.pos_ned_m - w.body.pos_ned_m,
                        w.estimator.vel_ned_m_s - w.body.vel_ned_m_s,
                    ]
                )
                nees.append(float(e @ np.linalg.solve(w.estimator.cov_pv, e)))
                inside += abs(w.body.pos_ned_m[1]) < 0.5
    if name == "linear_noise":
        assert 0.2 * len(nees) < inside < 0.8 * len(nees)  # both regions sampled
    else:
        assert w.vel_sigma_in_force_m_s[1] > w.vel_sigma_in_force_m_s[0]  # faster along y
    _assert_chi2(np.array(nees))
