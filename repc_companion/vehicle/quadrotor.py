"""Quadrotor/multirotor translational model (DESIGN.md section 3) and vehicle parameter sets.

State ``x = [p_ned (m), v_ned (m/s)]`` (n = 6); input ``u`` = thrust acceleration vector in NED
(m/s^2, m = 3)::

    p_dot = v
    v_dot = u + g e_z - k_drag v        (the translational part of the paper's eq. 21 with
                                         u = F R e_3 / m; NED, so gravity is +g e_z)

Hover ``u* = [0, 0, -g]``. With the optional linear drag ``k_drag`` (1/s, default 0) the model
stays affine, so ``is_linear`` is always True.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from repc_companion.vehicle._checks import require_finite
from repc_companion.vehicle.affine import AffineModel
from repc_companion.vehicle.thrust_curve import ThrustCurve


@dataclass(frozen=True)
class VehicleParams:
    """Multirotor parameters for the translational model and the attitude/thrust mapping.

    Attributes
    ----------
    name : str
        Human-readable identifier.
    mass_kg : float
        Mass (kg), > 0; must equal ``thrust_curve.mass_kg``.
    t_min_n : float
        Minimum commanded collective thrust (N) (motor idle), in [0, weight).
    tilt_max_rad : float
        Maximum tilt of the body z axis from vertical (rad), in (0, pi/2).
    thrust_curve : ThrustCurve
        Throttle <-> thrust model; defines ``t_max_n`` (see ``thrust_curve`` module).
    """

    name: str
    mass_kg: float
    t_min_n: float
    tilt_max_rad: float
    thrust_curve: ThrustCurve

    def __post_init__(self) -> None:
        require_finite("mass_kg", self.mass_kg)
        require_finite("t_min_n", self.t_min_n)
        require_finite("tilt_max_rad", self.tilt_max_rad)
        if self.mass_kg <= 0.0:
            raise ValueError(f"mass_kg must be > 0, got {self.mass_kg!r}")
        if not isinstance(self.thrust_curve, ThrustCurve):
            raise ValueError(f"thrust_curve must be a ThrustCurve, got {self.thrust_curve!r}")
        if not math.isclose(self.thrust_curve.mass_kg, self.mass_kg, rel_tol=1e-9):
            raise ValueError(
                f"thrust_curve.mass_kg={self.thrust_curve.mass_kg!r} differs from "
                f"mass_kg={self.mass_kg!r}"
            )
        if not 0.0 < self.tilt_max_rad < 0.5 * math.pi:
            raise ValueError(f"tilt_max_rad must be in (0, pi/2), got {self.tilt_max_rad!r}")
        if not 0.0 <= self.t_min_n < self.thrust_curve.hover_thrust_n:
            raise ValueError(
                f"t_min_n must be in [0, weight={self.thrust_curve.hover_thrust_n:.4g} N), "
                f"got {self.t_min_n!r}"
            )

    @property
    def t_max_n(self) -> float:
        """Maximum collective thrust (N), from the thrust curve."""
        return self.thrust_curve.t_max_n

    @property
    def gravity_m_s2(self) -> float:
        return self.thrust_curve.gravity_m_s2

    @property
    def hover_throttle(self) -> float:
        return self.thrust_curve.hover_throttle

    def input_bounds_ned_m_s2(self) -> tuple[np.ndarray, np.ndarray]:
        """Input box of DESIGN.md section 3, ``(u_lo, u_hi)``, each shape (3,), m/s^2, NED.

        ``|u_x|, |u_y| <= g tan(tilt_max)``, ``u_z in [-T_max/mass, -T_min/mass]``.
        Note: the box is not the tilt cone. At a horizontal corner (``|u_x| = |u_y|`` at the
        limit) or with ``-u_z < g`` the tilt exceeds ``tilt_max`` (44.7 deg for a 35 deg
        limit at hover thrust); the attitude mapping then clamps the tilt. ``tilt_cone_rows``
        gives linear rows that keep the tilt within the limit exactly.
        """
        h = self.gravity_m_s2 * math.tan(self.tilt_max_rad)
        lo = np.array([-h, -h, -self.t_max_n / self.mass_kg])
        hi = np.array([h, h, -self.t_min_n / self.mass_kg])
        return lo, hi

    def input_constraint_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The input box as half-planes ``G u <= g``: G shape (6, 3), g shape (6,).

        Rows 0-2 are the upper bounds of u_x, u_y, u_z; rows 3-5 the lower bounds (negated).
        """
        lo, hi = self.input_bounds_ned_m_s2()
        return np.vstack([np.eye(3), -np.eye(3)]), np.concatenate([hi, -lo])

    def tilt_cone_rows(self, n_facets: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """Inner polyhedral approximation of the tilt cone, ``G u <= 0``.

        The cone ``|u_xy| <= tan(tilt_max) (-u_z)`` is replaced by the regular ``n_facets``-gon
        inscribed in its cross-section: row k is
        ``cos(t_k) u_x + sin(t_k) u_y + tan(tilt_max) cos(pi / n_facets) u_z <= 0`` with
        ``t_k = 2 pi k / n_facets``. Every u satisfying all rows has tilt <= tilt_max.

        Returns
        -------
        G : ndarray, shape (n_facets, 3)
        g : ndarray, shape (n_facets,)
            Zeros.
        """
        if isinstance(n_facets, bool) or not isinstance(n_facets, int) or n_facets < 3:
            raise ValueError(f"n_facets must be an int >= 3, got {n_facets!r}")
        t = 2.0 * np.pi * np.arange(n_facets) / n_facets
        k = math.tan(self.tilt_max_rad) * math.cos(math.pi / n_facets)
        g_mat = np.column_stack([np.cos(t), np.sin(t), np.full(n_facets, k)])
        return g_mat, np.zeros(n_facets)


# The paper's 790 g quadrotor (sect. 3.2). Hover at 0.60 throttle with a half-linear curve gives
# T_max = 2.08 x weight (16.1 N), typical of a small racing-frame quadrotor with 5" props.
QUADROTOR_0_79KG = VehicleParams(
    name="quadrotor_0.79kg",
    mass_kg=0.79,
    t_min_n=1.5,  # ~0.19 g: motor idle
    tilt_max_rad=math.radians(35.0),
    thrust_curve=ThrustCurve(hover_throttle=0.60, mass_kg=0.79, thr_mdl_fac=0.5),
)

# The paper's 3.46 kg hexarotor (sect. 3.4). Hover at 0.55 gives T_max = 2.35 x weight (79.6 N);
# tilt limited to 30 deg because it flies on downward-looking visual odometry.
HEXAROTOR_3_46KG = VehicleParams(
    name="hexarotor_3.46kg",
    mass_kg=3.46,
    t_min_n=6.0,  # ~0.18 g: motor idle
    tilt_max_rad=math.radians(30.0),
    thrust_curve=ThrustCurve(hover_throttle=0.55, mass_kg=3.46, thr_mdl_fac=0.5),
)


class QuadrotorTranslational(AffineModel):
    """Translational multirotor dynamics in NED, input = thrust acceleration (DESIGN.md 3).

    Parameters
    ----------
    params : VehicleParams
        Mass, limits and thrust curve (only gravity is used by ``f``; the rest is for the
        input box and the attitude mapping).
    drag_per_s : float, optional
        Linear drag coefficient ``k_drag`` (1/s), >= 0; ``v_dot`` gains ``-k_drag v``.

    ``f(x, u) = [v, u + g e_z - k_drag v]``; x (6,), u (3,).
    """

    n = 6
    m = 3
    state_names = ("pos_n_m", "pos_e_m", "pos_d_m", "vel_n_m_s", "vel_e_m_s", "vel_d_m_s")
    input_names = ("acc_thrust_n_m_s2", "acc_thrust_e_m_s2", "acc_thrust_d_m_s2")

    def __init__(self, params: VehicleParams, drag_per_s: float = 0.0) -> None:
        self._init_common(params, drag_per_s)
        a_c = np.zeros((6, 6))
        a_c[0:3, 3:6] = np.eye(3)
        a_c[3:6, 3:6] = -self.drag_per_s * np.eye(3)
        b_c = np.zeros((6, 3))
        b_c[3:6, :] = np.eye(3)
        e_c = np.zeros(6)
        e_c[5] = self.gravity_m_s2
        self._set_affine(a_c, b_c, e_c)

    def _init_common(self, params: VehicleParams, drag_per_s: float) -> None:
        if not isinstance(params, VehicleParams):
            raise ValueError(f"params must be a VehicleParams, got {params!r}")
        require_finite("drag_per_s", drag_per_s)
        if drag_per_s < 0.0:
            raise ValueError(f"drag_per_s must be >= 0, got {drag_per_s!r}")
        self.params = params
        self.drag_per_s = float(drag_per_s)
        self.gravity_m_s2 = params.gravity_m_s2

    def nominal_input(self, x: np.ndarray) -> np.ndarray:
        """Hover ``u* = [0, 0, -g]`` (m/s^2, NED), shape (3,), independent of x."""
        return np.array([0.0, 0.0, -self.gravity_m_s2])

    def reference_thrust(self, vel_ned_m_s: np.ndarray, dt_s: float) -> np.ndarray:
        """Thrust accelerations that carry the model along a velocity reference.

        Parameters
        ----------
        vel_ned_m_s : ndarray, shape (K + 1, 3)
            Reference velocities v_0 .. v_K, one period ``dt_s`` apart.
        dt_s : float

        Returns
        -------
        ndarray, shape (K, 3)
            a_k with ``v_{k+1} = e^{-c dt} v_k + (1 - e^{-c dt}) / c (a_k + g e_z)``, the exact
            step of ``v_dot = a + g e_z - c v`` (c = k_drag) under a constant a_k:
            ``a_k = c (v_{k+1} - e^{-c dt} v_k) / (1 - e^{-c dt}) - g e_z``, and
            ``(v_{k+1} - v_k) / dt - g e_z`` without drag. The path's acceleration, the drag
            and gravity fed forward; hover for a constant zero velocity.
        """
        v = np.asarray(vel_ned_m_s, dtype=float)
        c = self.drag_per_s
        if c * dt_s > 1e-9:
            decay = math.exp(-c * dt_s)
            a = c * (v[1:] - decay * v[:-1]) / (1.0 - decay)
        else:
            a = (v[1:] - v[:-1]) / dt_s
        a[:, 2] -= self.gravity_m_s2
        return a


class QuadrotorTranslationalLag(QuadrotorTranslational):
    """The translational model with the autopilot's attitude/thrust response as a first-order
    lag of the thrust acceleration (beyond DESIGN.md section 3's n = 6 model).

    State ``x = [p_ned (3), v_ned (3), a_ned (3)]`` (n = 9), where ``a`` is the thrust
    acceleration the vehicle actually produces; input ``u`` = commanded thrust acceleration::

        p_dot = v,   v_dot = a + g e_z - k_drag v,   a_dot = (u - a) / lag_s

    Without the lag a velocity-constrained plan keeps accelerating until the limit and the
    vehicle overshoots by about ``a * lag_s``; with it the plan cuts the command early.
    """

    n = 9
    state_names = (*QuadrotorTranslational.state_names,
                   "acc_thrust_n_m_s2", "acc_thrust_e_m_s2", "acc_thrust_d_m_s2")

    def __init__(self, params: VehicleParams, lag_s: float = 0.1,
                 drag_per_s: float = 0.0) -> None:
        self._init_common(params, drag_per_s)
        require_finite("lag_s", lag_s)
        if lag_s <= 0.0:
            raise ValueError(f"lag_s must be > 0, got {lag_s!r}")
        self.lag_s = float(lag_s)
        a_c = np.zeros((9, 9))
        a_c[0:3, 3:6] = np.eye(3)
        a_c[3:6, 3:6] = -self.drag_per_s * np.eye(3)
        a_c[3:6, 6:9] = np.eye(3)
        a_c[6:9, 6:9] = -np.eye(3) / self.lag_s
        b_c = np.zeros((9, 3))
        b_c[6:9, :] = np.eye(3) / self.lag_s
        e_c = np.zeros(9)
        e_c[5] = self.gravity_m_s2
        self._set_affine(a_c, b_c, e_c)
