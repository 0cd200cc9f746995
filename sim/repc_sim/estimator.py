"""The autopilot's onboard estimator: a linear Kalman filter on
x = [p_ned_m (3), v_ned_m_s (3), accel_bias_ned_m_s2 (3)], driven by the IMU mean acceleration
at the control period and corrected by position (mocap) or position + velocity (VO) with the
measurement variance in force. Its mean and 6x6 [p, v] covariance are what ODOMETRY reports.

The filter is :class:`LinearKF`: filterpy's ``KalmanFilter`` predict/update (Joseph-form
covariance update), operation for operation, so the two agree bit for bit
(tests/sim/test_estimator_reference.py flies both). It is written out here because importing
filterpy imports scipy.stats, 1.2-2.4 s of every plant start.
"""

from __future__ import annotations

import numpy as np

from repc_sim.sensors import Measurement


class LinearKF:
    """x_{k+1} = F x_k + B u_k + w (cov Q); z = H x + v (cov R). ``x`` (n,), ``P`` (n, n)."""

    def __init__(self, F: np.ndarray, B: np.ndarray, Q: np.ndarray, x: np.ndarray,
                 P: np.ndarray, inv=np.linalg.inv):
        self.F, self.B, self.Q, self.x, self.P, self.inv = F, B, Q, x, P, inv
        self._I = np.eye(F.shape[0])

    def predict(self, u: np.ndarray) -> None:
        self.x = self.F @ self.x + self.B @ u
        self.P = (self.F @ self.P) @ self.F.T + self.Q

    def update(self, z: np.ndarray, R: np.ndarray, H: np.ndarray) -> None:
        y = z - H @ self.x
        pht = self.P @ H.T
        k = pht @ self.inv(H @ pht + R)
        self.x = self.x + k @ y
        i_kh = self._I - k @ H
        self.P = (i_kh @ self.P) @ i_kh.T + (k @ R) @ k.T


def _inv_spd(s: np.ndarray) -> np.ndarray:
    """Inverse of the (k, k) innovation covariance; 1/diag when it is diagonal (the axes are
    decoupled here), else a general inverse."""
    d = np.diagonal(s)
    if np.count_nonzero(s) == d.size:
        return np.diag(1.0 / d)
    return np.linalg.inv(s)


class NavEstimator:
    """Linear KF; see module docstring. dt_s is the prediction period."""

    def __init__(
        self,
        dt_s: float,
        accel_noise_m_s2: float,
        bias_walk_m_s2: float,
        bias_init_sigma_m_s2: float,
        pos0_ned_m: np.ndarray,
        pos0_sigma_m: float,
        vel0_sigma_m_s: float,
    ):
        i3 = np.eye(3)
        z3 = np.zeros((3, 3))
        f = np.block([[i3, dt_s * i3, -0.5 * dt_s**2 * i3], [z3, i3, -dt_s * i3], [z3, z3, i3]])
        g = np.vstack([0.5 * dt_s**2 * i3, dt_s * i3, z3])
        q = accel_noise_m_s2**2 * (g @ g.T)
        q[6:, 6:] += bias_walk_m_s2**2 * i3
        x0 = np.concatenate([np.asarray(pos0_ned_m, float), np.zeros(6)])
        p0 = np.diag(
            [pos0_sigma_m**2] * 3 + [vel0_sigma_m_s**2] * 3 + [bias_init_sigma_m_s2**2] * 3
        )
        self._kf = LinearKF(f, g, q, x0, p0, inv=_inv_spd)
        self._h_pos = np.hstack([i3, z3, z3])
        self._h_pos_vel = np.hstack([np.eye(6), np.zeros((6, 3))])
        self._cov: np.ndarray | None = None

    def predict(self, accel_ned_m_s2: np.ndarray) -> None:
        """Propagate one period with the (3,) measured NED acceleration (gravity removed)."""
        self._kf.predict(u=accel_ned_m_s2)
        self._cov = None

    def update(self, meas: Measurement) -> None:
        """Fuse a (3,) position or (6,) position+velocity measurement with its variance."""
        h = self._h_pos if meas.z.shape[0] == 3 else self._h_pos_vel
        self._kf.update(meas.z, R=np.diag(meas.var), H=h)
        self._cov = None

    @property
    def pos_ned_m(self) -> np.ndarray:
        """(3,) position mean."""
        return self._kf.x[0:3].copy()

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        """(3,) velocity mean."""
        return self._kf.x[3:6].copy()

    @property
    def accel_bias_ned_m_s2(self) -> np.ndarray:
        """(3,) estimated accelerometer bias."""
        return self._kf.x[6:9].copy()

    @property
    def cov_pv(self) -> np.ndarray:
        """(6, 6) covariance of [p, v] (symmetrized; cached until the next predict/update)."""
        if self._cov is None:
            p = self._kf.P[:6, :6]
            self._cov = 0.5 * (p + p.T)
        return self._cov
