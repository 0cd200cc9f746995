"""Collective thrust (N) <-> normalized throttle (0..1): the explicit thrust model.

Model (PX4 ``THR_MDL_FAC``, ArduPilot ``MOT_THST_EXPO``)::

    T(s) = T_max * ((1 - k) * s + k * s**2),   s in [0, 1], k = thr_mdl_fac in [0, 1]

``k`` is the quadratic share, as the autopilots define their parameter (PX4: "thrust =
(1 - factor) PWM + factor PWM^2"): ``k = 0`` is linear, ``k = 1`` purely quadratic (thrust ~
rotor speed^2, speed ~ throttle). Below, ``a = 1 - k`` is the linear share.

Consistency choice: ``T_max`` is *derived* from the hover throttle and the mass, so that
``T(hover_throttle) == mass * g`` holds by construction::

    T_max = mass * g / (a * s_h + (1 - a) * s_h**2)

The hover throttle is what one measures in flight (PX4 ``MPC_THR_HOVER``); a wrong value shows
up as a constant z-axis acceleration disturbance that the model learner corrects online.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from repc_companion.vehicle._checks import require_finite
from repc_companion.vehicle.constants import GRAVITY_M_S2


@dataclass(frozen=True)
class ThrustCurve:
    """Thrust curve ``T(s) = T_max ((1 - k) s + k s^2)`` anchored at hover.

    Attributes
    ----------
    hover_throttle : float
        Throttle in (0, 1) at which the thrust equals the weight ``mass_kg * g``.
    mass_kg : float
        Vehicle mass (kg), > 0.
    thr_mdl_fac : float
        Quadratic share ``k`` in [0, 1] (0 = linear, 1 = quadratic): the autopilot's
        ``THR_MDL_FAC`` (PX4) or ``MOT_THST_EXPO`` (ArduPilot), copied as it is.
    gravity_m_s2 : float
        Gravity used for the hover anchor (m/s^2), > 0.
    """

    hover_throttle: float
    mass_kg: float
    thr_mdl_fac: float = 0.5
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        require_finite("hover_throttle", self.hover_throttle)
        require_finite("mass_kg", self.mass_kg)
        require_finite("thr_mdl_fac", self.thr_mdl_fac)
        require_finite("gravity_m_s2", self.gravity_m_s2)
        if not 0.0 < self.hover_throttle < 1.0:
            raise ValueError(f"hover_throttle must be in (0, 1), got {self.hover_throttle!r}")
        if self.mass_kg <= 0.0:
            raise ValueError(f"mass_kg must be > 0, got {self.mass_kg!r}")
        if not 0.0 <= self.thr_mdl_fac <= 1.0:
            raise ValueError(f"thr_mdl_fac must be in [0, 1], got {self.thr_mdl_fac!r}")
        if self.gravity_m_s2 <= 0.0:
            raise ValueError(f"gravity_m_s2 must be > 0, got {self.gravity_m_s2!r}")

    @property
    def linear_share(self) -> float:
        """``a = 1 - thr_mdl_fac``: the linear term's share of the curve."""
        return 1.0 - self.thr_mdl_fac

    @property
    def t_max_n(self) -> float:
        """Thrust at full throttle (N), derived from the hover anchor."""
        s, a = self.hover_throttle, self.linear_share
        return self.mass_kg * self.gravity_m_s2 / (a * s + (1.0 - a) * s * s)

    @property
    def hover_thrust_n(self) -> float:
        """Weight ``mass_kg * g`` (N), the thrust at ``hover_throttle``."""
        return self.mass_kg * self.gravity_m_s2

    def thrust_n(self, throttle: float | np.ndarray) -> float | np.ndarray:
        """Thrust (N) at a throttle; the throttle is clipped to [0, 1] first.

        Scalar in -> float out; array in -> array of the same shape.
        """
        a = self.linear_share
        if isinstance(throttle, float | int):      # scalar fast path (the control loop)
            s = min(max(float(throttle), 0.0), 1.0) if throttle == throttle else math.nan
            return self.t_max_n * (a * s + (1.0 - a) * s * s)
        s = np.clip(np.asarray(throttle, dtype=float), 0.0, 1.0)
        t = self.t_max_n * (a * s + (1.0 - a) * s * s)
        return float(t) if t.ndim == 0 else t

    def throttle(self, thrust_n: float | np.ndarray) -> float | np.ndarray:
        """Throttle in [0, 1] producing a thrust (N); thrust is clipped to [0, T_max] first.

        Inverts the quadratic with the cancellation-free root
        ``s = 2 r / (a + sqrt(a^2 + 4 (1 - a) r))``, ``r = T / T_max`` (exact for a = 0 and 1).
        """
        a = self.linear_share
        if isinstance(thrust_n, float | int) and thrust_n == thrust_n:   # scalar fast path
            r = min(max(float(thrust_n) / self.t_max_n, 0.0), 1.0)
            if not r > 0.0:
                return 0.0
            den = a + math.sqrt(a * a + 4.0 * (1.0 - a) * r)
            return min(max(2.0 * r / (den if den > 0.0 else 1.0), 0.0), 1.0)
        r = np.clip(np.asarray(thrust_n, dtype=float) / self.t_max_n, 0.0, 1.0)
        den = a + np.sqrt(a * a + 4.0 * (1.0 - a) * r)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(r > 0.0, 2.0 * r / np.where(den > 0.0, den, 1.0), 0.0)
        s = np.clip(s, 0.0, 1.0)
        return float(s) if s.ndim == 0 else s
