"""The autopilot's own attitude controller: attitude P -> body-rate PID -> mixer (PX4-like).

It tracks an attitude (or body-rate) setpoint plus a normalized collective thrust and outputs
per-rotor throttle commands. Torques are computed in physical units (J * angular-acceleration
command), then allocated to rotors with the pseudo-inverse of the allocation matrix; the
collective part keeps every rotor at the commanded normalized throttle, so the rotor thrust
curve (vehicle.py) applies to the `thrust` a companion sends.

It runs at the physics rate (500 Hz) on plain floats: numpy's per-call overhead on 3-vectors
would dominate the lockstep speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


class AttitudeController:
    """Attitude P + rate PID + mixer for one vehicle (plain-float implementation)."""

    def __init__(self, vehicle: VehicleParams):
        g = vehicle.attitude
        self._att_p = tuple(g.att_p)
        self._rate_p = tuple(g.rate_p_1_s)
        self._rate_i = tuple(g.rate_i_1_s2)
        self._rate_d = tuple(g.rate_d)
        self._rate_max = tuple(g.rate_max_rad_s)
        self._i_limit = g.rate_i_limit_rad_s2
        self._inertia = tuple(vehicle.inertia_kg_m2)
        alloc = vehicle.allocation_matrix()
        self._torque_to_rotor = [tuple(row) for row in np.linalg.pinv(alloc[1:, :])]  # n x 3
        self._idle = vehicle.idle_throttle
        self._n = vehicle.rotor_count
        self._tmax = vehicle.rotor_max_thrust_n
        self._k = vehicle.thrust_model_factor
        self.reset()

    def reset(self) -> None:
        """Clear the rate integrator and the derivative memory."""
        self._integ = [0.0, 0.0, 0.0]
        self._prev_rate: tuple | None = None
        self._cmd: AttitudeCommand | None = None

    def _setpoint_floats(self, cmd: AttitudeCommand) -> None:
        # Plain-float copies of the setpoint, once per command object: arithmetic on numpy
        # scalars is several times slower than on floats in this 500 Hz loop.
        if cmd is not self._cmd:
            self._cmd = cmd
            self._q_sp = None if cmd.q_wxyz is None else tuple(float(v) for v in cmd.q_wxyz)
            self._rates_sp = tuple(float(v) for v in cmd.rates_frd_rad_s)
            self._thrust = float(cmd.thrust_norm)

    def rate_setpoint(self, q_wxyz, cmd: AttitudeCommand) -> tuple[float, float, float]:
        """Body-rate setpoint (3 floats) from the attitude error (quaternion P law):
        q_e = q^-1 (x) q_sp, omega_sp = 2 sign(q_e,w) K_p q_e,xyz, limited per axis."""
        self._setpoint_floats(cmd)
        m = self._rate_max
        if self._q_sp is None:
            r = self._rates_sp
            return _clip(r[0], m[0]), _clip(r[1], m[1]), _clip(r[2], m[2])
        aw, ax, ay, az = q_wxyz
        ax, ay, az = -ax, -ay, -az
        bw, bx, by, bz = self._q_sp
        ew = aw * bw - ax * bx - ay * by - az * bz
        ex = aw * bx + ax * bw + ay * bz - az * by
        ey = aw * by - ax * bz + ay * bw + az * bx
        ez = aw * bz + ax * by - ay * bx + az * bw
        s = 2.0 if ew >= 0.0 else -2.0
        p = self._att_p
        return _clip(s * p[0] * ex, m[0]), _clip(s * p[1] * ey, m[1]), _clip(s * p[2] * ez, m[2])

    def update(
        self, q_wxyz, omega_frd_rad_s, cmd: AttitudeCommand, dt_s: float, landed: bool
    ) -> list[float]:
        """One controller step.

        Parameters
        ----------
        q_wxyz : 4 floats, current attitude. omega_frd_rad_s : 3 floats, current body rate.
        cmd : the setpoint. dt_s : step. landed : no torque and frozen integrators on the ground.

        Returns
        -------
        list of n per-rotor throttle commands in [idle, 1] (all 0 when motors are off).
        """
        n = self._n
        if cmd.motors_off:
            self.reset()
            return [0.0] * n
        self._setpoint_floats(cmd)
        thrust = min(max(self._thrust, self._idle), 1.0)
        k = self._k
        base_n = self._tmax * ((1.0 - k) * thrust + k * thrust * thrust)
        if landed:
            self.reset()
            t0 = t1 = t2 = 0.0
        else:
            s0, s1, s2 = self.rate_setpoint(q_wxyz, cmd)
            w0, w1, w2 = omega_frd_rad_s
            prev = self._prev_rate or (w0, w1, w2)
            self._prev_rate = (w0, w1, w2)
            i0, i1, i2 = self._integ
            lim = self._i_limit
            e0, e1, e2 = s0 - w0, s1 - w1, s2 - w2
            i0 = _clip(i0 + e0 * dt_s, lim)
            i1 = _clip(i1 + e1 * dt_s, lim)
            i2 = _clip(i2 + e2 * dt_s, lim)
            self._integ = [i0, i1, i2]
            kp, ki, kd = self._rate_p, self._rate_i, self._rate_d
            a0 = kp[0] * e0 + ki[0] * i0 - kd[0] * (w0 - prev[0]) / dt_s
            a1 = kp[1] * e1 + ki[1] * i1 - kd[1] * (w1 - prev[1]) / dt_s
            a2 = kp[2] * e2 + ki[2] * i2 - kd[2] * (w2 - prev[2]) / dt_s
            jx, jy, jz = self._inertia
            # tau = J alpha + omega x (J omega)
            t0 = jx * a0 + (w1 * jz * w2 - w2 * jy * w1)
            t1 = jy * a1 + (w2 * jx * w0 - w0 * jz * w2)
            t2 = jz * a2 + (w0 * jy * w1 - w1 * jx * w0)
        out = []
        tmax = self._tmax
        idle = self._idle
        k1 = 1.0 - k
        k1sq, k4, k2 = k1 * k1, 4.0 * k, 2.0 * k
        for a, b, c in self._torque_to_rotor:
            t = (base_n + a * t0 + b * t1 + c * t2) / tmax
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            # inverse thrust curve (vehicle.throttle_for_thrust)
            u = t if k < 1e-9 else (math.sqrt(k1sq + k4 * t) - k1) / k2
            out.append(idle if u < idle else u)
        return out
