import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link._mav import mavlink
from repc_companion.link.codec import odometry_from_fields
from repc_companion.link.covariance import unpack_upper_triangle
from repc_companion.link.measurement_noise import (
    NoiseMapping,
    measurement_noise,
    measurement_noise_from_source,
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


def _tri(diag):
    """Upper triangle (21,) of diag(diag) (6,), NaN first when diag is None (unknown)."""
    if diag is None:
        return [math.nan] * 21
    m = np.diag(diag)
    return [m[i, j] for i in range(6) for j in range(i, 6)]


def _source(pos=(1.0, 2.0, -1.0), vel=(0.1, 0.0, 0.0), pose_var=None, vel_var=None,
            quality=0, estimator=mavlink.MAV_ESTIMATOR_TYPE_VIO):
    """A decoded ODOMETRY of the VIO / mocap component (197)."""
    nan3 = (math.nan,) * 3
    return odometry_from_fields(
        123_000, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, pos,
        (1.0, 0.0, 0.0, 0.0), vel, nan3,
        _tri(None if pose_var is None else [*pose_var, 1e-4, 1e-4, 1e-4]),
        _tri(None if vel_var is None else [*vel_var, 1e-4, 1e-4, 1e-4]),
        0, estimator, quality, src_system=1, src_component=197)


def test_source_covariance_is_v_floored():
    """The source's own covariance is the measurement noise (floored at sigma_best^2)."""
    r = measurement_noise_from_source(
        _source(pose_var=(0.03 ** 2, 0.03 ** 2, 1e-8), vel_var=(0.2 ** 2, 1e-9, 0.1 ** 2)), M)
    assert (r.pos_source, r.vel_source) == ("vo-covariance", "vo-covariance")
    np.testing.assert_allclose(np.diag(r.V), [9e-4, 9e-4, 0.02 ** 2, 0.04, 0.05 ** 2, 0.01])
    assert not r.V.flags.writeable and np.count_nonzero(r.V - np.diag(np.diag(r.V))) == 0


def test_mocap_without_velocity_is_unmeasured_there():
    """Motion capture sends no velocity (NaN values, unknown covariance): that block carries
    no information (sigma_worst), the position block is the mocap's variance."""
    r = measurement_noise_from_source(
        _source(vel=(math.nan,) * 3, pose_var=(0.0301 ** 2,) * 3, quality=100,
                estimator=mavlink.MAV_ESTIMATOR_TYPE_MOCAP), M)
    assert (r.pos_source, r.vel_source) == ("vo-covariance", "unmeasured")
    np.testing.assert_allclose(np.diag(r.V), [0.0301 ** 2] * 3 + [1.0] * 3)


def test_source_quality_when_no_covariance_and_failed_is_worst():
    r = measurement_noise_from_source(_source(quality=70), M)
    sp, sv = sigma_from_quality(70, 0.02, 0.5), sigma_from_quality(70, 0.05, 1.0)
    assert (r.pos_source, r.vel_source) == ("vo-quality", "vo-quality")
    np.testing.assert_allclose(np.diag(r.V), [sp * sp] * 3 + [sv * sv] * 3)
    # MAVLink quality -1: the odometry has failed, whatever covariance it still sends
    r = measurement_noise_from_source(_source(quality=-1, pose_var=(1e-4,) * 3,
                                              vel_var=(1e-4,) * 3), M)
    assert (r.pos_source, r.vel_source) == ("vo-failed", "vo-failed")
    np.testing.assert_allclose(np.diag(r.V), [0.25] * 3 + [1.0] * 3)


def test_source_saying_nothing_usable_gives_none():
    """Quality 0 (MAVLink: unknown) without a covariance, or no position: None (the daemon
    then uses the autopilot's covariance)."""
    assert measurement_noise_from_source(_source(quality=0), M) is None
    assert measurement_noise_from_source(_source(pos=(math.nan,) * 3, quality=90), M) is None
    # a covariance for the position only and an unknown quality: velocity says nothing
    assert measurement_noise_from_source(_source(pose_var=(1e-4,) * 3), M) is None


@settings(max_examples=200, deadline=None, derandomize=True)
@given(pv=st.lists(st.floats(0.0, 10.0), min_size=3, max_size=3),
       vv=st.one_of(st.none(), st.lists(st.floats(0.0, 10.0), min_size=3, max_size=3)),
       q=st.integers(-1, 100), vel_nan=st.booleans())
def test_source_v_is_never_below_the_floors(pv, vv, q, vel_nan):
    """Whatever the source reports, V is diagonal, finite and at least sigma_best^2 per axis
    (the belief is never more confident than the configured floors)."""
    vel = (math.nan,) * 3 if vel_nan else (0.5, 0.0, 0.0)
    r = measurement_noise_from_source(_source(vel=vel, pose_var=pv, vel_var=vv, quality=q), M)
    if r is None:
        assert not vel_nan and vv is None and not 1 <= q <= 100 and q != -1
        return
    d = np.diag(r.V)
    assert np.isfinite(d).all()
    assert (d[:3] >= 0.02 ** 2).all() and (d[3:] >= 0.05 ** 2).all()
    assert (d <= np.array([max(x, 0.25) for x in pv] + [10.0 if vv else 1.0] * 3)).all()


@pytest.mark.parametrize("key,value", [("vo_component_id", 256), ("vo_component_id", -1),
                                       ("vo_system_id", 0), ("vo_system_id", 256),
                                       ("vo_max_age_s", 0), ("vo_max_age_s", "soon")])
def test_vo_source_settings_errors_name_the_field_and_value(key, value):
    from repc_companion.config import ConfigError, build_settings

    with pytest.raises(ConfigError) as exc:
        build_settings({"link": {key: value}})
    msg = str(exc.value)
    assert msg.startswith(f"link.{key}:") and repr(value) in msg, msg


def test_source_and_autopilot_v_are_cached_apart():
    """Alternating the two reports (every cycle with a position source) keeps returning the
    same read-only V object for each: neither evicts the other's cache."""
    src = _source(vel=(math.nan,) * 3, pose_var=(0.03 ** 2,) * 3, quality=100)
    cov = np.diag([1e-4] * 6)
    a1 = measurement_noise(0, M, pose_cov=cov, pose_cov_usable=True, vel_cov=cov,
                           vel_cov_usable=True).V
    s1 = measurement_noise_from_source(src, M).V
    a2 = measurement_noise(0, M, pose_cov=cov, pose_cov_usable=True, vel_cov=cov,
                           vel_cov_usable=True).V
    s2 = measurement_noise_from_source(src, M).V
    assert a1 is a2 and s1 is s2 and not np.array_equal(a1, s1)
