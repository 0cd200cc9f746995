"""The autopilot's own attitude controller: attitude P -> body-rate PID -> mixer (PX4-like).

It tracks an attitude (or body-rate) setpoint plus a normalized collective thrust and outputs
per-rotor throttle commands. Torques are computed in physical units (J * angular-acceleration
command), then allocated to rotors with the pseudo-inverse of the allocation matrix; the
collective part keeps every rotor at the commanded normalized throttle, so the rotor thrust
curve (vehicle.py) applies to the `thrust` a companion sends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from repc_sim.frames import cross3, quat_conj, quat_mul
from repc_sim.vehicle import VehicleParams


@dataclass
class AttitudeCommand:
    """What the rate/attitude loops track.

    q_wxyz : (4,) attitude setpoint body->NED, or None to track ``rates_frd_rad_s``.
    rates_frd_rad_s : (3,) body-rate setpoint (used when q_wxyz is None).
    thrust_norm : collective throttle in [0, 1].
    motors_off : True when disarmed (rotors stopped, integrators reset).
    """

    q_wxyz: np.ndarray | None
    rates_frd_rad_s: np.ndarray
    thrust_norm: float
    motors_off: bool = False


class AttitudeController:
    """Attitude P + rate PID + mixer for one vehicle."""

    def __init__(self, vehicle: VehicleParams):
        g = vehicle.attitude
        self._vehicle = vehicle
        self._att_p = np.array(g.att_p)
        self._rate_p = np.array(g.rate_p_1_s)
        self._rate_i = np.array(g.rate_i_1_s2)
        self._rate_d = np.array(g.rate_d)
        self._rate_max = np.array(g.rate_max_rad_s)
        self._i_limit = g.rate_i_limit_rad_s2
        self._inertia = np.array(vehicle.inertia_kg_m2)
        alloc = vehicle.allocation_matrix()
        self._torque_to_rotor = np.linalg.pinv(alloc[1:, :])  # (n, 3)
        self._idle = vehicle.idle_throttle
        self._n = vehicle.rotor_count
        self.reset()

    def reset(self) -> None:
        """Clear the rate integrator and the derivative memory."""
        self._integ = np.zeros(3)
        self._prev_rate = None

    def rate_setpoint(self, q_wxyz: np.ndarray, cmd: AttitudeCommand) -> np.ndarray:
        """(3,) body-rate setpoint from the attitude error (quaternion P law)."""
        if cmd.q_wxyz is None:
            return np.minimum(np.maximum(cmd.rates_frd_rad_s, -self._rate_max), self._rate_max)
        q_err = quat_mul(quat_conj(q_wxyz), cmd.q_wxyz)
        sign = 1.0 if q_err[0] >= 0.0 else -1.0
        rate = 2.0 * sign * self._att_p * q_err[1:]
        return np.minimum(np.maximum(rate, -self._rate_max), self._rate_max)

    def update(
        self,
        q_wxyz: np.ndarray,
        omega_frd_rad_s: np.ndarray,
        cmd: AttitudeCommand,
        dt_s: float,
        landed: bool,
    ) -> np.ndarray:
        """One controller step.

        Parameters
        ----------
        q_wxyz : (4,) current attitude. omega_frd_rad_s : (3,) current body rate.
        cmd : the setpoint. dt_s : step. landed : integrators are frozen on the ground.

        Returns
        -------
        (n,) per-rotor throttle commands in [0, 1] (0 when motors are off).
        """
        if cmd.motors_off:
            self.reset()
            return np.zeros(self._n)
        thrust = min(max(cmd.thrust_norm, self._idle), 1.0)
        rate_sp = self.rate_setpoint(q_wxyz, cmd)
        err = rate_sp - omega_frd_rad_s
        if not landed:
            lim = self._i_limit
            self._integ = np.minimum(np.maximum(self._integ + err * dt_s, -lim), lim)
        d_rate = (
            np.zeros(3) if self._prev_rate is None else (omega_frd_rad_s - self._prev_rate) / dt_s
        )
        self._prev_rate = omega_frd_rad_s
        alpha = self._rate_p * err + self._rate_i * self._integ - self._rate_d * d_rate
        if landed:
            alpha = alpha * 0.0  # no torque demand while sitting on the ground at idle
        torque = self._inertia * alpha + cross3(omega_frd_rad_s, self._inertia * omega_frd_rad_s)
        v = self._vehicle
        base_n = v.thrust_n(thrust)
        rotor_n = base_n + self._torque_to_rotor @ torque
        throttle = v.throttle_for_thrust(rotor_n)
        return np.minimum(np.maximum(throttle, self._idle), 1.0)
