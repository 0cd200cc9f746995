"""Each learner on a known smooth disturbance field over a flown path (issue 3 acceptance).

Stream: 60 s at 100 Hz of the back-and-forth path of conftest.py in a spatially varying wind;
targets are the per-period velocity residuals with noise. Held-out points: another lap (other
phase, other input noise). Stated normalized-MSE bounds (per output):
"""

from __future__ import annotations

import numpy as np
import pytest

from repc_companion.adaptation import (
    ISSGPR,
    LWPR,
    ISSGPRSettings,
    LuenbergerObserver,
    LWPRSettings,
    ObserverSettings,
)

from ._adapt_streams import nmse

NMSE_ISSGPR = 0.02  # held-out, D = 200 (measured ~0.001-0.003)
NMSE_LWPR = 0.12  # held-out, defaults (measured ~0.005-0.065, 20 fields)
NMSE_OBSERVER = 0.1  # one-step-ahead along the stream (reactive: no held-out notion)
DT_S = 0.01


def _train(learner, stream):
    online = np.empty_like(stream.rho)
    for k, (z, y) in enumerate(zip(stream.zeta, stream.rho)):
        online[k] = learner.predict(z)  # before seeing the sample
        learner.update(z, y)
    return online


@pytest.mark.parametrize(
    "make, bound",
    [
        (lambda: ISSGPR(ISSGPRSettings(), 9, 3), NMSE_ISSGPR),
        (lambda: LWPR(LWPRSettings(), 9, 3), NMSE_LWPR),
    ],
    ids=["issgpr", "lwpr"],
)
def test_learner_reaches_the_stated_heldout_nmse(make, bound, train_stream, heldout_stream):
    learner = make()
    _train(learner, train_stream)
    pred = np.array([learner.predict(z) for z in heldout_stream.zeta])
    err = nmse(pred, heldout_stream.rho_true)
    assert np.all(err < bound), err
    # and it is a real fit: the untrained learner (zero prediction) has NMSE >= 1
    assert np.all(nmse(np.zeros_like(pred), heldout_stream.rho_true) >= 1.0)


def test_observer_tracks_the_field_one_step_ahead(train_stream):
    obs = LuenbergerObserver(ObserverSettings(), 9, 3, DT_S)
    online = _train(obs, train_stream)
    half = train_stream.rho.shape[0] // 2
    err = nmse(online[half:], train_stream.rho_true[half:])
    assert np.all(err < NMSE_OBSERVER), err


def test_lwpr_places_fields_along_the_path_only(train_stream):
    lwpr = LWPR(LWPRSettings(), 9, 3)
    _train(lwpr, train_stream)
    assert 0 < lwpr.n_fields < LWPRSettings().max_fields
    # every centre is a visited point (fields only where data is)
    c = lwpr.centres
    d = np.min(np.linalg.norm(c[:, None, :6] - train_stream.zeta[None, ::10, :6], axis=2), axis=1)
    assert np.all(d < 0.1)


def test_issgpr_on_the_flown_path_equals_batch_ridge(train_stream):
    """The production settings (D = 200) on the flown-path stream: incremental = batch."""
    learner = ISSGPR(ISSGPRSettings(), 9, 3)
    _train(learner, train_stream)
    phi = np.array([learner.features(z) for z in train_stream.zeta])
    a = phi.T @ phi + learner.noise_var * np.eye(phi.shape[1])
    w_batch = np.linalg.solve(a, phi.T @ train_stream.rho)
    np.testing.assert_allclose(learner.weights, w_batch, rtol=0, atol=1e-8)
