"""Fitting ISSGPR hyperparameters (``adaptation.fit``): the marginal likelihood and its
gradient, recovery of known length scales, the learner's evidence, the daemon's training
pairs, and the ``fit-issgpr`` command's errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from repc_companion.adaptation.fit import (
    _nlml_and_grad,
    fit_hyperparameters,
    gp_log_marginal_likelihood,
    ssgp_log_marginal_likelihood,
    subsample,
    training_pairs,
)
from repc_companion.adaptation.settings import ISSGPRSettings
from repc_companion.cli import main

from ._flightlog import write_flight_log


def _se(z, ell, sf):
    zs = z / np.asarray(ell)
    r2 = np.sum((zs[:, None, :] - zs[None, :, :]) ** 2, axis=2)
    return sf**2 * np.exp(-0.5 * r2)


def _draw(n, ell, sf, sn, p, seed):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.0, 4.0, size=(n, len(ell)))
    k = _se(z, ell, sf) + 1e-9 * np.eye(n)
    f = np.linalg.cholesky(k) @ rng.standard_normal((n, p))
    return z, f + sn * rng.standard_normal((n, p))


def test_log_ml_matches_direct_formula():
    z, y = _draw(60, [0.7, 1.5], 0.8, 0.1, 2, seed=1)
    k = _se(z, [0.7, 1.5], 0.8) + 0.1**2 * np.eye(60)
    _, logdet = np.linalg.slogdet(k)
    direct = sum(-0.5 * y[:, j] @ np.linalg.solve(k, y[:, j]) - 0.5 * logdet
                 - 30 * math.log(2 * math.pi) for j in range(2))
    assert gp_log_marginal_likelihood(z, y, [0.7, 1.5], 0.8, 0.1) == pytest.approx(direct)
    # an inf length scale ignores its input
    z3 = np.c_[z, np.random.default_rng(2).normal(size=60)]
    assert gp_log_marginal_likelihood(z3, y, [0.7, 1.5, math.inf], 0.8, 0.1) == \
        pytest.approx(direct)


def test_gradient_matches_finite_differences():
    z, y = _draw(50, [0.7, 1.5, 3.0], 0.8, 0.1, 2, seed=3)
    theta = np.log([0.9, 1.2, 2.0, 0.6, 0.2])
    _, g = _nlml_and_grad(theta, z, y)
    h = 1e-6
    num = np.array([(_nlml_and_grad(theta + h * e, z, y)[0]
                     - _nlml_and_grad(theta - h * e, z, y)[0]) / (2 * h)
                    for e in np.eye(len(theta))])
    np.testing.assert_allclose(g, num, rtol=1e-4, atol=1e-4)


def test_fit_recovers_known_hyperparameters():
    ell, sf, sn = [0.5, 2.0], 1.0, 0.1
    z, y = _draw(400, ell, sf, sn, 3, seed=4)
    start = ISSGPRSettings(length_scales=(1.0, 1.0), signal_std=0.3, noise_std=0.3)
    res = fit_hyperparameters(z, y, start, n_points=400, seed=0)
    assert res.converged
    np.testing.assert_allclose(res.length_scales, ell, rtol=0.25)
    assert res.signal_std == pytest.approx(sf, rel=0.4)
    assert res.noise_std == pytest.approx(sn, rel=0.15)
    assert res.log_ml > res.log_ml_start
    fitted = res.settings(start)
    assert fitted.length_scales == res.length_scales and fitted.n_frequencies == 200


def test_fit_keeps_ignored_inputs_and_is_deterministic():
    z, y = _draw(200, [0.8, 1.0], 0.5, 0.05, 1, seed=5)
    z = np.c_[z, np.random.default_rng(6).normal(size=200)]
    start = ISSGPRSettings(length_scales=(1.0, 1.0, math.inf))
    a = fit_hyperparameters(z, y, start, n_points=150, seed=7)
    b = fit_hyperparameters(z, y, start, n_points=150, seed=7)
    assert a == b and a.n_points == 150 and math.isinf(a.length_scales[2])
    with pytest.raises(ValueError, match="2 length scales"):
        fit_hyperparameters(z, y, ISSGPRSettings(length_scales=(1.0, 1.0)))
    np.testing.assert_array_equal(subsample(10, 20, 0), np.arange(10))


def test_learner_evidence_is_the_feature_gp_evidence():
    z, y = _draw(80, [0.7, 1.5], 0.8, 0.1, 2, seed=8)
    s = ISSGPRSettings(n_frequencies=30, length_scales=(0.7, 1.5), signal_std=0.8,
                       noise_std=0.1)
    from repc_companion.adaptation.issgpr import ISSGPR

    phi = np.array([ISSGPR(s, 2, 2, impl="numpy").features(r) for r in z])
    k = phi @ phi.T + 0.01 * np.eye(80)
    _, logdet = np.linalg.slogdet(k)
    direct = sum(-0.5 * y[:, j] @ np.linalg.solve(k, y[:, j]) - 0.5 * logdet
                 - 40 * math.log(2 * math.pi) for j in range(2))
    assert ssgp_log_marginal_likelihood(s, z, y) == pytest.approx(direct, rel=1e-9)
    # with many features the learner's evidence approaches the exact GP's
    many = ISSGPRSettings(n_frequencies=600, length_scales=(0.7, 1.5), signal_std=0.8,
                          noise_std=0.1)
    exact = gp_log_marginal_likelihood(z, y, (0.7, 1.5), 0.8, 0.1)
    assert ssgp_log_marginal_likelihood(many, z, y) == pytest.approx(exact, rel=0.05)


def test_training_pairs_are_what_the_daemon_learner_is_fed():
    from repc_companion.adaptation.factory import make_adaptation
    from repc_companion.config import build_settings, merge
    from repc_companion.demo.scenarios import DEFAULTS, SCENARIOS

    st = build_settings(merge(DEFAULTS, SCENARIOS["fan_wind_circle"]))
    n, dt = st.model.n, st.controller.dt_s
    rng = np.random.default_rng(9)
    trans = []
    for _ in range(30):
        x_prev = rng.normal(size=n)
        u = np.array([0.0, 0.0, -9.81]) + 0.3 * rng.normal(size=3)
        x_k = x_prev + 0.002 * rng.normal(size=n)
        trans.append((x_k, u, x_prev))
    trans.append((np.full(n, np.nan), u, x_prev))                # rejected, as in flight
    z, y, counts = training_pairs(st.adaptation, st.model, dt, trans)

    adapt = make_adaptation(st.adaptation, st.model, dt)          # the daemon's ISSGPR
    seen = []
    real_update = adapt.learner.update

    def spy(zeta, rho):
        seen.append((np.array(zeta), np.array(rho)))
        return real_update(zeta, rho)

    adapt.learner.update = spy
    for t in trans:
        adapt.observe(*t)
    assert len(seen) == len(z) == 30
    np.testing.assert_array_equal(z, np.array([s[0] for s in seen]))
    np.testing.assert_array_equal(y, np.array([s[1] for s in seen]))
    assert counts == {str(k): v for k, v in adapt.counts.items()}


@pytest.mark.parametrize("make,needle", [
    (lambda p: p / "missing.mcap", "no such file"),
    (lambda p: (p / "junk.mcap").write_bytes(b"not an mcap") and p / "junk.mcap",
     "not a readable MCAP flight log"),
])
def test_cli_bad_log_is_one_line(tmp_path, capsys, make, needle):
    path = make(tmp_path)
    assert main(["fit-issgpr", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and str(path) in err and len(err.splitlines()) == 1


def test_cli_rejects_too_few_points(tmp_path, capsys):
    assert main(["fit-issgpr", str(tmp_path / "x.mcap"), "--points", "3"]) == 2
    assert "--points 3" in capsys.readouterr().err


def _synthetic_log(tmp_path, with_settings=True):
    """A short logged flight (state + control each cycle) climbing and circling, as the
    daemon writes it; ``demo --log`` adds the settings as metadata."""
    from repc_companion.config import merge
    from repc_companion.demo.scenarios import DEFAULTS, SCENARIOS

    rng = np.random.default_rng(10)
    cycles = []
    for k in range(400):
        t = 0.01 * k
        ang = 0.5 * t
        pos = [1.5 * math.cos(ang), 1.5 * math.sin(ang), -min(1.2, 0.5 * t)]
        vel = [-0.75 * math.sin(ang), 0.75 * math.cos(ang), -0.5 if t < 2.4 else 0.0]
        vel = (np.array(vel) + 0.001 * rng.normal(size=3)).tolist()
        cycles.append((t, pos, vel, [0.1 * math.cos(ang), 0.1 * math.sin(ang), -9.81]))
    cfg = merge(DEFAULTS, SCENARIOS["fan_wind_circle"]) if with_settings else None
    return write_flight_log(tmp_path, cycles, cfg)


def test_cli_fits_a_logged_flight(tmp_path, capsys):
    import yaml

    log = _synthetic_log(tmp_path)
    out = tmp_path / "fit.yaml"
    assert main(["fit-issgpr", str(log), "--out", str(out), "--points", "150"]) == 0
    text = capsys.readouterr().out
    assert "training pairs" in text and "fitted" in text and "log marginal likelihood" in text
    issgpr = yaml.safe_load(out.read_text())["adaptation"]["issgpr"]
    assert len(issgpr["length_scales"]) == 9       # (p, v, u): the lag states stay inf
    assert issgpr["noise_std"] > 0 and issgpr["signal_std"] > 0


def test_cli_log_without_settings_asks_for_config(tmp_path, capsys):
    log = _synthetic_log(tmp_path, with_settings=False)
    assert main(["fit-issgpr", str(log)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--config" in err and len(err.splitlines()) == 1


def test_thrust_acceleration_is_rebuilt_like_the_daemon():
    from types import SimpleNamespace

    from repc_companion.adaptation.fit_command import _thrust_acc
    from repc_companion.service.cycle import ControlCycle

    a = np.array([0.3, -0.2, -9.7])
    q = np.array([0.98, 0.1, -0.15, 0.05])
    q /= np.linalg.norm(q)
    daemon = ControlCycle._thrust_acc(SimpleNamespace(_a_filt=a), SimpleNamespace(q_wxyz=q))
    np.testing.assert_allclose(_thrust_acc(a, q), daemon, rtol=1e-12)
