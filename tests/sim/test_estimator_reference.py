"""The plant's Kalman filter (repc_sim.estimator.LinearKF) against an independent one,
filterpy's ``KalmanFilter``: the same model, measurements and inputs give the same mean and
covariance, bit for bit (it is filterpy's algorithm written out, not a different one), over
random mixes of predictions and position / position + velocity updates."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from repc_sim.estimator import NavEstimator, _inv_spd
from repc_sim.sensors import Measurement

DT_S = 0.01


def _pair(seed: int, accel_noise: float, pos0_sigma: float):
    rng = np.random.default_rng(seed)
    pos0 = rng.normal(0.0, 2.0, 3)
    ours = NavEstimator(DT_S, accel_noise, 1e-3, 0.05, pos0, pos0_sigma, 0.01)
    ref = KalmanFilter(dim_x=9, dim_z=3, dim_u=3)
    ref.inv = _inv_spd
    kf = ours._kf
    ref.F, ref.B, ref.Q = kf.F.copy(), kf.B.copy(), kf.Q.copy()
    ref.x, ref.P = kf.x.copy(), kf.P.copy()
    return rng, ours, ref


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), accel_noise=st.floats(0.01, 2.0),
       pos0_sigma=st.floats(1e-3, 0.5), vo_every=st.integers(0, 7))
def test_the_plant_filter_equals_filterpy_bit_for_bit(seed, accel_noise, pos0_sigma, vo_every):
    rng, ours, ref = _pair(seed, accel_noise, pos0_sigma)
    h_pos = np.hstack([np.eye(3), np.zeros((3, 6))])
    h_pv = np.hstack([np.eye(6), np.zeros((6, 3))])
    for k in range(300):
        acc = rng.normal(0.0, 3.0, 3)
        ours.predict(acc)
        ref.predict(u=acc)
        if k % 3:
            continue
        vo = vo_every and k % vo_every == 0
        z = rng.normal(0.0, 1.0, 6 if vo else 3)
        var = rng.uniform(1e-6, 0.1, z.shape)
        ours.update(Measurement(z, var, 100))
        ref.update(z, R=np.diag(var), H=h_pv if vo else h_pos)
        assert np.array_equal(ours._kf.x, ref.x)
        assert np.array_equal(ours._kf.P, ref.P)
    assert np.array_equal(ours.pos_ned_m, ref.x[:3]) and np.array_equal(ours.vel_ned_m_s,
                                                                         ref.x[3:6])
    p = ref.P[:6, :6]
    assert np.array_equal(ours.cov_pv, 0.5 * (p + p.T))


def test_a_plant_start_does_not_import_filterpy_or_scipy_stats():
    import subprocess
    import sys
    code = ("import sys, repc_sim.world, repc_sim.cli; "
            "print(sorted(m for m in sys.modules if m.startswith(('filterpy', 'scipy.stats'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.strip()
    assert out == "[]"
