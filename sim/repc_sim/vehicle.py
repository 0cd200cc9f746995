"""Multirotor parameter sets (the paper's 0.79 kg quadrotor and 3.46 kg hexarotor) and the
rotor thrust curve.

Thrust curve (PX4's THR_MDL_FAC form): per-rotor thrust
``f_n = rotor_max_thrust_n * ((1 - k) * u + k * u**2)`` for throttle ``u`` in [0, 1],
``k = thrust_model_factor``. With k > 0 thrust is not linear in throttle, so the hover throttle
is not weight / max thrust.
"""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class AttitudeGains(BaseModel):
    """Autopilot attitude P + body-rate PID gains (PX4-like, in physical units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    att_p: Vec3 = [6.5, 6.5, 2.8]
    rate_p_1_s: Vec3 = [25.0, 25.0, 10.0]
    rate_i_1_s2: Vec3 = [10.0, 10.0, 5.0]
    rate_d: Vec3 = [0.3, 0.3, 0.0]
    rate_max_rad_s: Vec3 = [3.8, 3.8, 3.5]
    rate_i_limit_rad_s2: float = Field(default=10.0, gt=0)


class VehicleParams(BaseModel):
    """Physical parameters of a multirotor (FRD body frame, NED world frame)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    vehicle_id: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    mass_kg: float = Field(gt=0)
    inertia_kg_m2: Vec3
    rotor_count: int = Field(ge=4, le=8)
    arm_length_m: float = Field(gt=0)
    rotor_max_thrust_n: float = Field(gt=0)
    thrust_model_factor: float = Field(ge=0, le=1)
    motor_time_constant_s: float = Field(gt=0)
    yaw_moment_coeff_m: float = Field(gt=0)
    drag_coeff_n_s_m: Vec3
    idle_throttle: float = Field(ge=0, lt=0.5)
    attitude: AttitudeGains = AttitudeGains()

    # --- derived quantities -------------------------------------------------------------
    def thrust_n(self, throttle: np.ndarray | float) -> np.ndarray | float:
        """Per-rotor thrust (N) of throttle in [0, 1] (any shape)."""
        k = self.thrust_model_factor
        return self.rotor_max_thrust_n * ((1.0 - k) * throttle + k * throttle * throttle)

    def throttle_for_thrust(self, thrust_n: np.ndarray | float) -> np.ndarray | float:
        """Inverse of :meth:`thrust_n` (thrust clipped to [0, max]), any shape."""
        k = self.thrust_model_factor
        t = np.minimum(
            np.maximum(np.asarray(thrust_n, dtype=float) / self.rotor_max_thrust_n, 0.0), 1.0
        )
        if k < 1e-9:
            return t
        return (-(1.0 - k) + np.sqrt((1.0 - k) ** 2 + 4.0 * k * t)) / (2.0 * k)

    def hover_throttle(self) -> float:
        """Normalized collective throttle that holds the weight (thrust `thrust` to send)."""
        return float(self.throttle_for_thrust(self.mass_kg * 9.80665 / self.rotor_count))

    def rotor_positions_frd_m(self) -> np.ndarray:
        """(n, 3) rotor positions in the body FRD frame (X layout, rotor 0 front-right)."""
        n = self.rotor_count
        ang = math.pi / n + 2.0 * math.pi * np.arange(n) / n
        return np.stack(
            [self.arm_length_m * np.cos(ang), self.arm_length_m * np.sin(ang), np.zeros(n)], axis=1
        )

    def rotor_spin_dirs(self) -> np.ndarray:
        """(n,) yaw-moment sign of each rotor (+1: its drag torque is +z body, i.e. yaw right)."""
        return np.array([(-1.0) ** i for i in range(self.rotor_count)])

    def allocation_matrix(self) -> np.ndarray:
        """(4, n) map from per-rotor thrust (N) to [collective N, tau_x, tau_y, tau_z] (N m).

        A rotor at r = (x, y, 0) pushing along -z_body gives tau = r x (0, 0, -f) = (-y f, x f, 0).
        """
        r = self.rotor_positions_frd_m()
        return np.vstack(
            [
                np.ones(self.rotor_count),
                -r[:, 1],
                r[:, 0],
                self.yaw_moment_coeff_m * self.rotor_spin_dirs(),
            ]
        )


PRESETS: dict[str, dict] = {
    # Paper sect. 3.2: 790 g quadrotor. Max thrust ~2.1x weight.
    "quadrotor_0p79kg": {
        "vehicle_id": "quadrotor",
        "mass_kg": 0.79,
        "inertia_kg_m2": [0.0042, 0.0042, 0.0075],
        "rotor_count": 4,
        "arm_length_m": 0.12,
        "rotor_max_thrust_n": 4.1,
        "thrust_model_factor": 0.45,
        "motor_time_constant_s": 0.02,
        "yaw_moment_coeff_m": 0.016,
        "drag_coeff_n_s_m": [0.25, 0.25, 0.35],
        "idle_throttle": 0.05,
    },
    # Paper sect. 3.4: 3.46 kg hexarotor with visual odometry.
    "hexarotor_3p46kg": {
        "vehicle_id": "hexarotor",
        "mass_kg": 3.46,
        "inertia_kg_m2": [0.065, 0.065, 0.12],
        "rotor_count": 6,
        "arm_length_m": 0.33,
        "rotor_max_thrust_n": 11.5,
        "thrust_model_factor": 0.35,
        "motor_time_constant_s": 0.04,
        "yaw_moment_coeff_m": 0.02,
        "drag_coeff_n_s_m": [0.6, 0.6, 0.9],
        "idle_throttle": 0.05,
        "attitude": {
            "att_p": [5.0, 5.0, 2.5],
            "rate_p_1_s": [16.0, 16.0, 6.0],
            "rate_i_1_s2": [6.0, 6.0, 3.0],
            "rate_d": [0.2, 0.2, 0.0],
            "rate_max_rad_s": [3.0, 3.0, 2.0],
        },
    },
}
