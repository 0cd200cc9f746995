"""6-DOF rigid-body multirotor (paper eq. 21, written in NED/FRD) with first-order motor lag,
the nonlinear rotor thrust curve, linear body-frame drag against the air and ground contact.

Eq. (21): p' = v;  v' = (1/m) F R e3 - g e3 (ENU in the paper; here NED: v' = -(F/m) R e3 + g e3
plus drag / m);  xi' = S omega (we integrate the quaternion instead);
omega' = J^-1 (tau - omega x J omega).
"""

from __future__ import annotations

import math

import numpy as np

from repc_sim.frames import cross3, quat_integrate, quat_to_rot, yaw_only
from repc_sim.vehicle import VehicleParams

GRAVITY_M_S2 = 9.80665


class MultirotorBody:
    """True state of the vehicle and its integrator.

    Attributes
    ----------
    pos_ned_m (3,), vel_ned_m_s (3,), q_wxyz (4,) body FRD -> NED, omega_frd_rad_s (3,),
    rotor_throttle (n,) the lagged motor states, landed (bool), accel_ned_m_s2 (3,) last
    substep acceleration.
    """

    def __init__(self, vehicle: VehicleParams, pos_ned_m: np.ndarray, q_wxyz: np.ndarray):
        self.vehicle = vehicle
        self.pos_ned_m = np.array(pos_ned_m, dtype=float)
        self.vel_ned_m_s = np.zeros(3)
        self.q_wxyz = np.array(q_wxyz, dtype=float)
        self.omega_frd_rad_s = np.zeros(3)
        self.rotor_throttle = np.zeros(vehicle.rotor_count)
        self.landed = self.pos_ned_m[2] >= -1e-6
        if self.landed:
            self.pos_ned_m[2] = 0.0
        self._alloc = vehicle.allocation_matrix()
        self._inertia = np.array(vehicle.inertia_kg_m2)
        self._drag = np.array(vehicle.drag_coeff_n_s_m)
        self._tau_m = vehicle.motor_time_constant_s
        self._mass = vehicle.mass_kg
        self.thrust_n = 0.0
        self._h_cached = -1.0
        self._lag = 0.0

    def substep(self, throttle_cmd: np.ndarray, wind_ned_m_s: np.ndarray, h_s: float) -> None:
        """Advance the state by h_s with rotor throttle commands (n,) and wind (3,) NED."""
        if h_s != self._h_cached:
            self._h_cached, self._lag = h_s, 1.0 - math.exp(-h_s / self._tau_m)
        self.rotor_throttle += (throttle_cmd - self.rotor_throttle) * self._lag
        wrench = self._alloc @ self.vehicle.thrust_n(self.rotor_throttle)
        self.thrust_n = float(wrench[0])
        rot = quat_to_rot(self.q_wxyz)
        air_body = rot.T @ (self.vel_ned_m_s - wind_ned_m_s)
        force_body = -self._drag * air_body
        force_body[2] -= wrench[0]
        accel = rot @ force_body / self._mass
        accel[2] += GRAVITY_M_S2
        if self.landed and accel[2] >= 0.0:
            # Sitting on the ground: the ground reaction cancels everything.
            self.vel_ned_m_s[:] = 0.0
            self.omega_frd_rad_s[:] = 0.0
            self.q_wxyz = yaw_only(self.q_wxyz)
            self.pos_ned_m[2] = 0.0
            return
        self.landed = False
        om = self.omega_frd_rad_s
        tau = wrench[1:]
        om_dot = (tau - cross3(om, self._inertia * om)) / self._inertia
        vel_old = self.vel_ned_m_s
        self.vel_ned_m_s = vel_old + accel * h_s
        self.pos_ned_m += 0.5 * h_s * (vel_old + self.vel_ned_m_s)  # trapezoid: exact for const a
        self.omega_frd_rad_s = om + om_dot * h_s
        self.q_wxyz = quat_integrate(self.q_wxyz, self.omega_frd_rad_s, h_s)
        if self.pos_ned_m[2] >= 0.0:
            # Touch-down: vertical speed is absorbed; rest level once below a gentle speed.
            self.pos_ned_m[2] = 0.0
            if self.vel_ned_m_s[2] > 0.0:
                self.vel_ned_m_s[2] = 0.0
            self.landed = True
            self.vel_ned_m_s[:] = 0.0
            self.omega_frd_rad_s[:] = 0.0
            self.q_wxyz = yaw_only(self.q_wxyz)
