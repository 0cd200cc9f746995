import itertools
import math

import numpy as np
import pytest

from repc_companion.link.covariance import unpack_upper_triangle
from repc_companion.link.measurement_noise import (
    NoiseMapping,
    measurement_noise,
    sigma_from_quality,
)

M = NoiseMapping(sigma_pos_best_m=0.02, sigma_pos_worst_m=0.5, sigma_vel_best_m_s=0.05,
                 sigma_vel_worst_m_s=1.0)


def test_quality_map_endpoints_and_monotone():
    assert sigma_from_quality(100, 0.02, 0.5) == pytest.approx(0.02)
    assert sigma_from_quality(0, 0.02, 0.5) == pytest.approx(0.5)
    assert sigma_from_quality(50, 0.02, 0.5) == pytest.approx(0.02 + 0.48 * 0.25)
    s = [sigma_from_quality(q, 0.02, 0.5) for q in range(101)]
    assert all(a >= b for a, b in itertools.pairwise(s))
    assert sigma_from_quality(-1, 0.02, 0.5) == 0.5
    assert sigma_from_quality(101, 0.02, 0.5) == 0.5


def test_reported_diagonal_preferred_and_floored():
    diag = [0.01, 0.04, 1e-9, 1, 1, 1]
    cov = np.diag(diag)
    r = measurement_noise(90, M, pose_cov=cov, pose_cov_usable=True)
    assert r.pos_source == "covariance" and r.vel_source == "quality"
    np.testing.assert_allclose(np.diag(r.V)[:3], [0.01, 0.04, 0.02 ** 2])
    s = sigma_from_quality(90, 0.05, 1.0)
    np.testing.assert_allclose(np.diag(r.V)[3:], [s * s] * 3)
    assert r.V.shape == (6, 6) and np.count_nonzero(r.V - np.diag(np.diag(r.V))) == 0


def test_unusable_covariance_falls_back_to_quality_then_worst():
    cov, info = unpack_upper_triangle([math.nan] * 21, 6)
    r = measurement_noise(100, M, pose_cov=cov, pose_cov_usable=info.usable)
    assert r.pos_source == "quality"
    np.testing.assert_allclose(np.diag(r.V)[:3], [0.02 ** 2] * 3)
    bad = np.array([[1.0, 5.0], [5.0, 1.0]])
    r2 = measurement_noise(-1, M, pose_cov=np.pad(bad, (0, 4)), pose_cov_usable=False)
    assert (r2.pos_source, r2.vel_source) == ("worst", "worst")
    np.testing.assert_allclose(np.diag(r2.V), [0.25] * 3 + [1.0] * 3)


def test_mapping_validation():
    with pytest.raises(ValueError):
        NoiseMapping(sigma_pos_best_m=0.6, sigma_pos_worst_m=0.5)
    with pytest.raises(ValueError):
        NoiseMapping(exponent=0)
