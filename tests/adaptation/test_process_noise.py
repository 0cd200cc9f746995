"""Measuring the process noise W on a flight (``adaptation.process_noise`` and the
``fit-process-noise`` command): the k-step error algebra against closed forms, a flight
simulated with a known W gives that W back, a disturbance correlated over the horizon asks for
more than its one-step size, and the command's errors are one line."""

from __future__ import annotations

import numpy as np
import pytest

from repc_companion.adaptation.factory import make_adaptation
from repc_companion.adaptation.process_noise import (
    corrected_residuals,
    fit_process_noise,
    k_step_errors,
    open_loop_std,
)
from repc_companion.adaptation.settings import AdaptationSettings
from repc_companion.cli import main
from repc_companion.control.discretize import Discretizer
from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslational

from ._flightlog import write_flight_log

DT_S = 0.01
HOVER = np.array([0.0, 0.0, -9.80665])


def _model():
    model = QuadrotorTranslational(QUADROTOR_0_79KG)
    disc = Discretizer(model, DT_S)
    a = disc.linearize(np.zeros(6), HOVER).A
    return model, disc, a


def _w(level_m_s2: float) -> np.ndarray:
    sa = level_m_s2 * DT_S             # as config.controller_settings builds it (n = 6)
    return np.diag([(0.5 * sa * DT_S) ** 2] * 3 + [sa ** 2] * 3)


def test_open_loop_std_of_a_random_walk_grows_with_sqrt_k():
    w = np.diag([1.0, 4.0])
    for k in (1, 4, 25):
        assert np.allclose(open_loop_std(np.eye(2), w, k), np.sqrt(k) * np.array([1.0, 2.0]))


def test_k_step_errors_sum_the_residuals_through_a():
    _, _, a = _model()
    r = np.tile(np.array([0, 0, 0, 1e-3, -2e-3, 0.0]), (30, 1))   # constant: fully correlated
    e = k_step_errors([r, r[:5]], a, 10)                          # the 5-long run is too short
    assert e.shape == (21, 6)
    assert np.allclose(e[:, 3:6], 10 * r[0, 3:6])                 # grows like k, not sqrt(k)
    # position: sum_j (k-1-j) dt v_j
    assert np.allclose(e[:, 0:3], 45 * DT_S * r[0, 3:6] + 10 * r[0, 0:3])
    assert k_step_errors([r[:5]], a, 10).shape == (0, 6)


def _flight(seed: int, level_m_s2: float, steps: int, correlated_s: float = 0.0):
    """A hovering flight simulated with the model itself plus a velocity disturbance of
    ``level_m_s2`` per period: white, or AR(1) with time constant ``correlated_s`` (the same
    one-step std). Returns the (t, pos, vel, u) cycles."""
    disc = _model()[1]
    rng = np.random.default_rng(seed)
    x = np.zeros(6)
    d = np.zeros(3)
    phi = np.exp(-DT_S / correlated_s) if correlated_s else 0.0
    cycles = []
    for k in range(steps):
        p_ref = np.array([0.0, 0.0, -1.0 if k > 20 else 0.0])
        u = HOVER + 4.0 * (p_ref - x[:3]) - 3.0 * x[3:]
        cycles.append((k * DT_S, x[:3].tolist(), x[3:].tolist(), u.tolist()))
        d = phi * d + np.sqrt(1 - phi ** 2) * rng.normal(0.0, level_m_s2 * DT_S, 3)
        x = disc.predict(x, u)
        x[3:] += d
    return cycles


def _transitions(cycles):
    xs = [np.array(p + v, float) for _t, p, v, _u in cycles]
    us = [np.array(u, float) for *_, u in cycles]
    return [(xs[k], us[k - 1], xs[k - 1]) for k in range(1, len(xs))]


def _runs(trans):
    """The residual runs of ``trans`` without adaptation (the flights' noise is all there)."""
    model, disc, _ = _model()
    return corrected_residuals(make_adaptation(AdaptationSettings(kind="none"), model, DT_S),
                               trans, disc.predict)


def _measured(seed, level_m_s2, steps, correlated_s=0.0):
    """A simulated flight's residual runs and their measurement against W at 0.5."""
    runs = _runs(_transitions(_flight(seed, level_m_s2, steps, correlated_s)))
    return runs, fit_process_noise(runs, _model()[2], _w(0.5), 0.5, 25)


def test_a_flight_with_known_white_noise_gives_its_level_back():
    runs, fit = _measured(3, 1.2, 6000)
    assert len(runs) == 1 and runs[0].shape == (5999, 6)
    assert fit.steps == (1, 5, 10, 25)
    assert np.allclose(fit.model_m_s[-1], 5 * 0.5 * DT_S, rtol=1e-6)
    assert np.all(np.abs(fit.level_m_s2 - 1.2) < 0.12), fit.level_m_s2


def test_a_disturbance_correlated_over_the_horizon_needs_a_larger_level():
    fit = _measured(4, 0.3, 6000, correlated_s=1.0)[1]
    one_step = fit.measured_m_s[0] / DT_S           # the per-period size: about 0.3
    assert np.all(np.abs(one_step - 0.3) < 0.05)
    assert np.all(fit.level_m_s2 > 3 * one_step)    # ~ sqrt(25) for a near-constant one


def test_a_gap_in_the_cycles_starts_a_new_run():
    trans = _transitions(_flight(5, 0.5, 200))
    trans = trans[:80] + trans[100:]
    runs = _runs(trans)
    assert [len(r) for r in runs] == [80, len(trans) - 80]


def test_only_the_cycles_the_daemon_learns_in_are_measured():
    """Landing / hold cycles (the autopilot flies, the logged command is not what flew) are
    left out and split the runs, as the daemon's learner and monitor skip them."""
    from repc_companion.adaptation.fit_command import transitions
    from repc_companion.telemetry import schema

    cycles = _flight(10, 0.5, 300)
    modes = ["takeoff"] * 100 + ["landing"] * 50 + ["mission"] * 150
    states = [schema.state_message(t, pos_ned_m=p, vel_ned_m_s=v, cov_diag=[1e-4] * 6,
                                   vo_quality_pct=100) for t, p, v, _u in cycles]
    controls = [schema.control_message(t, u_ned_m_s2=u, controller_index=0, hit=True,
                                       query_us=1.0, cycle_us=1.0, mode=m)
                for (t, _p, _v, u), m in zip(cycles, modes)]
    trans = transitions(states, controls, 6, DT_S)
    runs = _runs(trans)
    # airborne from the 0.3 m climb on; the landing block and the cycle after it are out
    assert [len(r) for r in runs][-1] == 149 and len(runs) == 2
    assert all(np.asarray(x_k)[2] < -0.3 for x_k, _u, _x_prev in trans)


def _cfg(level_m_s2):
    from repc_companion.config import merge
    from repc_companion.demo.scenarios import DEFAULTS, SCENARIOS
    return merge(merge(DEFAULTS, SCENARIOS["hover"]), {
        "vehicle": {"attitude_lag_s": None}, "adaptation": {"kind": "none"},
        "controller": {"process_noise_accel_m_s2": level_m_s2}})


def test_cli_measures_a_logged_flight_and_writes_the_overlay(tmp_path, capsys):
    import yaml

    log = write_flight_log(tmp_path, _flight(6, 0.9, 4000), _cfg(0.5))
    out = tmp_path / "w.yaml"
    assert main(["fit-process-noise", str(log), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "does NOT cover" in text and "process_noise_accel_m_s2 = 0.5" in text
    level = yaml.safe_load(out.read_text())["controller"]["process_noise_accel_m_s2"]
    assert len(level) == 3 and level[0] == level[1]       # one horizontal level
    assert all(abs(v - 0.9) < 0.12 for v in level), level
    # the same flight measured against the suggested per-axis levels asks for the same ones:
    # the required level does not depend on the W it is measured against
    (tmp_path / "again").mkdir()
    log2 = write_flight_log(tmp_path / "again", _flight(6, 0.9, 4000), _cfg(level))
    assert main(["fit-process-noise", str(log2)]) == 0
    text = capsys.readouterr().out
    assert f"process_noise_accel_m_s2 = [{level[0]:g}, {level[1]:g}, {level[2]:g}]" in text
    again = yaml.safe_load(text[text.index("controller:"):])
    assert np.allclose(again["controller"]["process_noise_accel_m_s2"], level, atol=2e-3)


def test_cli_says_when_the_level_covers_the_flight(tmp_path, capsys):
    log = write_flight_log(tmp_path, _flight(7, 0.2, 3000), _cfg(0.5))
    assert main(["fit-process-noise", str(log)]) == 0
    assert "the current 0.5 covers every axis" in capsys.readouterr().out


@pytest.mark.parametrize("steps,cfg,needle", [
    (20, True, "no run of 26 consecutive airborne controller cycles"),
    (300, False, "--config"),
])
def test_cli_errors_are_one_line(tmp_path, capsys, steps, cfg, needle):
    log = write_flight_log(tmp_path, _flight(8, 0.5, steps), _cfg(0.5) if cfg else None)
    assert main(["fit-process-noise", str(log)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and str(log) in err and len(err.splitlines()) == 1


def test_w_is_one_level_or_one_per_axis_in_the_settings():
    from repc_companion.config import build_settings

    def w_diag(level):
        s = build_settings({"controller": {"process_noise_accel_m_s2": level}})
        return np.diagonal(s.controller.process_noise)

    scalar, per_axis = w_diag(0.5), w_diag([0.5, 0.5, 1.0])
    assert scalar.shape == (9,)                                   # the lag model
    assert np.array_equal(scalar[3:6], [(0.5 * DT_S) ** 2] * 3)
    assert np.array_equal(per_axis[[0, 1, 3, 4, 6, 7]], scalar[[0, 1, 3, 4, 6, 7]])
    assert np.allclose(per_axis[[2, 5, 8]], 4 * scalar[[2, 5, 8]])  # W ~ level^2
    assert np.array_equal(w_diag([0.5] * 3), scalar)


@pytest.mark.parametrize("value", [-1.0, float("nan"), [1.0, 2.0], [0.5, -0.1, 0.5]])
def test_a_bad_w_level_names_the_field_and_the_value(value):
    from repc_companion.config import ConfigError, build_settings

    with pytest.raises(ConfigError) as exc:
        build_settings({"controller": {"process_noise_accel_m_s2": value}})
    msg = str(exc.value)
    assert msg.startswith("controller.process_noise_accel_m_s2") and str(value) in msg


def test_the_live_monitor_agrees_with_the_offline_measurement():
    from repc_companion.adaptation.process_noise import ModelErrorMonitor

    a = _model()[2]
    runs, fit = _measured(9, 0.8, 5000, correlated_s=0.3)
    mon = ModelErrorMonitor(a, _w(0.5), 25, DT_S, window_s=20.0)
    assert np.allclose(mon.model_std, fit.model_m_s[-1])
    seen = []
    for r in runs[0]:
        mon.update(r)
        seen.append(mon.ratio())
    assert seen[mon._warm - 2] is None and seen[-1] is not None
    # the sliding sum is the k-step error of the offline measurement, window for window
    e = k_step_errors(runs, a, 25)
    assert np.allclose(mon._s, e[-1], atol=1e-12)
    # a long average of its square: the offline level ratio (level needed / 0.5), within the
    # exponential average's weighting of the flight
    assert np.allclose(seen[-1], fit.level_m_s2 / 0.5, rtol=0.25), (seen[-1], fit.level_m_s2)
    assert np.all(mon.max_ratio >= seen[-1] - 1e-12)


def test_the_live_monitor_resets_on_a_bad_residual_and_on_request():
    from repc_companion.adaptation.process_noise import ModelErrorMonitor

    _, _, a = _model()
    mon = ModelErrorMonitor(a, _w(0.5), 25, DT_S, window_s=0.5)
    rng = np.random.default_rng(1)
    for _ in range(200):
        mon.update(np.concatenate([np.zeros(3), rng.normal(0, 0.5 * DT_S, 3)]))
    assert mon.ratio() is not None and np.all(np.abs(mon.ratio() - 1.0) < 0.5)
    mon.update(np.full(6, np.nan))
    assert mon.ratio() is None and np.all(mon._s == 0)
    mon.update(np.zeros(5))                                         # wrong shape: reset too
    assert mon.ratio() is None
