"""Skid-steer ground robot with low-level velocity loops, the paper's eq. 22.

State ``x = [x_m, y_m, theta_rad, w_l_rad_s, w_r_rad_s]`` (n = 5; position in the map frame,
heading, wheel angular speeds); input ``u = [v_des_m_s, omega_des_rad_s]`` (m = 2)::

    v     = R (w_l + w_r) / 2             omega = R (w_r - w_l) / T
    v_dot = F / m,  F   = -K_f (v - v_d)   omega_dot = tau / J,  tau = -K_tau (omega - omega_d)

    x_dot     = v cos(theta)                                  # eq. 22
    y_dot     = v sin(theta)                                  # eq. 22
    theta_dot = omega                                         # eq. 22
    w_l_dot   = v_dot / R - (T / (2 R)) omega_dot             # eq. 22
    w_r_dot   = v_dot / R + (T / (2 R)) omega_dot             # eq. 22

R is the wheel radius, T the track. Nonlinear (heading), analytic Jacobians. The nominal input
is the current ``(v, omega)`` so that the velocity loops are at rest at the linearization point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from repc_companion.vehicle._checks import require_finite, require_positive
from repc_companion.vehicle.base import DynamicsModel


@dataclass(frozen=True)
class SkidSteerParams:
    """Skid-steer robot parameters (SI units).

    Attributes
    ----------
    name : str
    wheel_radius_m : float
        R, > 0.
    track_m : float
        T, distance between left and right wheel contact lines, > 0.
    mass_kg : float
        m, > 0.
    inertia_kg_m2 : float
        J, yaw inertia about the vertical axis, > 0.
    k_f_n_s_m : float
        K_f, longitudinal velocity-loop gain (N per m/s), > 0.
    k_tau_n_m_s_rad : float
        K_tau, yaw-rate-loop gain (N m per rad/s), > 0.
    """

    name: str
    wheel_radius_m: float
    track_m: float
    mass_kg: float
    inertia_kg_m2: float
    k_f_n_s_m: float
    k_tau_n_m_s_rad: float

    def __post_init__(self) -> None:
        for field in (
            "wheel_radius_m",
            "track_m",
            "mass_kg",
            "inertia_kg_m2",
            "k_f_n_s_m",
            "k_tau_n_m_s_rad",
        ):
            require_positive(field, getattr(self, field))

    @property
    def v_time_constant_s(self) -> float:
        """Time constant m / K_f (s) of the longitudinal velocity loop."""
        return self.mass_kg / self.k_f_n_s_m

    @property
    def omega_time_constant_s(self) -> float:
        """Time constant J / K_tau (s) of the yaw-rate loop."""
        return self.inertia_kg_m2 / self.k_tau_n_m_s_rad


# A 50 kg four-wheel skid-steer platform (Clearpath Husky class: 0.33 m wheels, 0.555 m track,
# 0.99 x 0.67 m footprint -> J = m (l^2 + w^2) / 12 ~ 6 kg m^2). Gains give 0.2 s time constants
# for both velocity loops (well inside the 200 Hz / N = 10 horizon of the paper's sect. 3.3).
SKID_STEER_50KG = SkidSteerParams(
    name="skid_steer_50kg",
    wheel_radius_m=0.165,
    track_m=0.555,
    mass_kg=50.0,
    inertia_kg_m2=6.0,
    k_f_n_s_m=250.0,
    k_tau_n_m_s_rad=30.0,
)


class SkidSteer(DynamicsModel):
    """The paper's skid-steer model, eq. 22 (n = 5, m = 2, nonlinear)."""

    n = 5
    m = 2
    state_names = ("pos_x_m", "pos_y_m", "heading_rad", "wheel_l_rad_s", "wheel_r_rad_s")
    input_names = ("vel_des_m_s", "yaw_rate_des_rad_s")
    is_linear = False

    def __init__(self, params: SkidSteerParams = SKID_STEER_50KG) -> None:
        if not isinstance(params, SkidSteerParams):
            raise ValueError(f"params must be a SkidSteerParams, got {params!r}")
        self.params = params
        r, t = params.wheel_radius_m, params.track_m
        # Rows map (w_l, w_r) -> (v, omega).
        self._body_from_wheels = np.array([[0.5 * r, 0.5 * r], [-r / t, r / t]])
        # Columns map (v_dot, omega_dot) -> (w_l_dot, w_r_dot)  (eq. 22, last two rows).
        self._wheels_from_body = np.array([[1.0 / r, -0.5 * t / r], [1.0 / r, 0.5 * t / r]])
        self._kv_per_s = params.k_f_n_s_m / params.mass_kg
        self._kw_per_s = params.k_tau_n_m_s_rad / params.inertia_kg_m2

    @staticmethod
    def _check(x: np.ndarray, u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        if x.shape != (5,):
            raise ValueError(f"x must have shape (5,), got {x.shape}")
        if u is None:
            return x, np.zeros(2)
        u = np.asarray(u, dtype=float)
        if u.shape != (2,):
            raise ValueError(f"u must have shape (2,), got {u.shape}")
        return x, u

    def body_velocity(self, x: np.ndarray) -> np.ndarray:
        """``[v_m_s, omega_rad_s]`` from the wheel speeds of x (shape (5,)) -> shape (2,)."""
        x, _ = self._check(x)
        return self._body_from_wheels @ x[3:5]

    def wheel_speeds(self, v_m_s: float, omega_rad_s: float) -> np.ndarray:
        """Inverse of ``body_velocity``: ``[w_l, w_r]`` (rad/s), shape (2,)."""
        r, t = self.params.wheel_radius_m, self.params.track_m
        return np.array(
            [v_m_s / r - 0.5 * t * omega_rad_s / r, v_m_s / r + 0.5 * t * omega_rad_s / r]
        )

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """State derivative (eq. 22). x (5,), u (2,) -> (5,)."""
        x, u = self._check(x, u)
        v, omega = self._body_from_wheels @ x[3:5]
        v_dot = -self._kv_per_s * (v - u[0])  # F / m, F = -K_f (v - v_d)
        omega_dot = -self._kw_per_s * (omega - u[1])  # tau / J, tau = -K_tau (omega - omega_d)
        theta = x[2]
        wheel_dot = self._wheels_from_body @ np.array([v_dot, omega_dot])
        return np.array([v * math.cos(theta), v * math.sin(theta), omega, *wheel_dot])

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(df/dx (5, 5), df/du (5, 2))`` of eq. 22."""
        x, u = self._check(x, u)
        v, _ = self._body_from_wheels @ x[3:5]
        c, s = math.cos(x[2]), math.sin(x[2])
        dv_dw = self._body_from_wheels[0]  # (2,)
        domega_dw = self._body_from_wheels[1]  # (2,)
        a = np.zeros((5, 5))
        a[0, 2] = -v * s
        a[0, 3:5] = c * dv_dw
        a[1, 2] = v * c
        a[1, 3:5] = s * dv_dw
        a[2, 3:5] = domega_dw
        # d(v_dot, omega_dot)/d(w_l, w_r), then through the wheel map.
        d_acc_dw = np.vstack([-self._kv_per_s * dv_dw, -self._kw_per_s * domega_dw])
        a[3:5, 3:5] = self._wheels_from_body @ d_acc_dw
        b = np.zeros((5, 2))
        b[3:5, :] = self._wheels_from_body @ np.diag([self._kv_per_s, self._kw_per_s])
        return a, b

    def nominal_input(self, x: np.ndarray) -> np.ndarray:
        """Current ``(v, omega)`` from the wheel speeds: the velocity loops' rest input. (2,)."""
        return self.body_velocity(x)

    def longitudinal_velocity_rows(
        self, v_min_m_s: float, v_max_m_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """State rows ``G x <= g`` for ``v_min <= R (w_l + w_r) / 2 <= v_max``.

        Returns G shape (2, 5) (row 0 upper bound, row 1 lower bound) and g shape (2,).
        """
        return self._velocity_rows("v", 0, v_min_m_s, v_max_m_s)

    def yaw_rate_rows(
        self, omega_min_rad_s: float, omega_max_rad_s: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """State rows ``G x <= g`` for ``omega_min <= R (w_r - w_l) / T <= omega_max``.

        Returns G shape (2, 5) (row 0 upper bound, row 1 lower bound) and g shape (2,).
        """
        return self._velocity_rows("omega", 1, omega_min_rad_s, omega_max_rad_s)

    def _velocity_rows(
        self, what: str, row: int, lo: float, hi: float
    ) -> tuple[np.ndarray, np.ndarray]:
        require_finite(f"{what}_min", lo)
        require_finite(f"{what}_max", hi)
        if not lo < hi:
            raise ValueError(f"{what}_min={lo!r} must be < {what}_max={hi!r}")
        g_mat = np.zeros((2, 5))
        g_mat[0, 3:5] = self._body_from_wheels[row]
        g_mat[1, 3:5] = -self._body_from_wheels[row]
        return g_mat, np.array([float(hi), -float(lo)])
