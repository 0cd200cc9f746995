"""Long streams (10^5 samples): the recursions stay equal to their batch references and the
learners stay inside their memory bounds. Slow: excluded from the default run."""

from __future__ import annotations

import numpy as np
import pytest

from repc_companion.adaptation import ISSGPR, LWPR, ISSGPRSettings, LWPRSettings, SampleStatus
from repc_companion.bench.adaptation import _stream

N_SAMPLES = 100_000


@pytest.mark.slow
@pytest.mark.parametrize("gram", ["inverse", "cholesky"])
def test_issgpr_after_1e5_samples_equals_batch_ridge(gram):
    zeta, rho = _stream(N_SAMPLES, seed=5)
    learner = ISSGPR(ISSGPRSettings(n_frequencies=50, gram_update=gram), 9, 3)
    s = 2 * learner.settings.n_frequencies
    a = learner.noise_var * np.eye(s)
    b = np.zeros((s, 3))
    for start in range(0, N_SAMPLES, 5000):
        chunk = slice(start, start + 5000)
        for z, y in zip(zeta[chunk], rho[chunk]):
            assert learner.update(z, y) is SampleStatus.ACCEPTED
        phi = np.array([learner.features(z) for z in zeta[chunk]])
        a += phi.T @ phi
        b += phi.T @ rho[chunk]
    w_batch = np.linalg.solve(a, b)
    scale = np.max(np.abs(w_batch))
    assert np.max(np.abs(learner.weights - w_batch)) < 1e-6 * max(scale, 1.0)


@pytest.mark.slow
def test_lwpr_over_1e5_samples_stays_under_its_cap_and_finite():
    zeta, rho = _stream(N_SAMPLES, seed=6)
    cfg = LWPRSettings(max_fields=150)
    lwpr = LWPR(cfg, 9, 3)
    for z, y in zip(zeta, rho):
        assert lwpr.update(z, y) is SampleStatus.ACCEPTED
    assert lwpr.n_fields == 150 and lwpr.n_replaced_fields > 0
    assert lwpr._stats.shape[0] == 150
    pred = np.array([lwpr.predict(z) for z in zeta[-2000:]])
    assert np.all(np.isfinite(pred))
