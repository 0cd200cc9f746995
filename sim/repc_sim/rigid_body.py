"""6-DOF rigid-body multirotor (paper eq. 21, written in NED/FRD) with first-order motor lag,
the nonlinear rotor thrust curve, linear body-frame drag against the air and ground contact.

Eq. (21): p' = v;  v' = (1/m) F R e3 - g e3 in the paper's z-up frame; here in NED with the
thrust along -z_body and linear drag: v' = (R (-F e3 - D R^T (v - w))) / m + g e3;
xi' = S omega (we integrate the quaternion instead);  omega' = J^-1 (tau - omega x J omega).
Integration: semi-implicit Euler for velocity and rates, trapezoid for position, exact
quaternion exponential for constant rate over a substep. Plain floats (speed).
"""

from __future__ import annotations

import math

import numpy as np

from repc_sim.vehicle import VehicleParams

GRAVITY_M_S2 = 9.80665


class MultirotorBody:
    """True state of the vehicle and its integrator.

    Attributes
    ----------
    pos_ned_m (3,), vel_ned_m_s (3,), q_wxyz (4,) body FRD -> NED, omega_frd_rad_s (3,),
    rotor_throttle (n,) lagged motor states, landed (bool), thrust_n (float) total rotor thrust.
    """

    def __init__(self, vehicle: VehicleParams, pos_ned_m: np.ndarray, q_wxyz: np.ndarray):
        self.vehicle = vehicle
        self.pos_ned_m = np.array(pos_ned_m, dtype=float)
        self.vel_ned_m_s = np.zeros(3)
        self.q_wxyz = np.array(q_wxyz, dtype=float)
        self.omega_frd_rad_s = np.zeros(3)
        self.rotor_throttle = np.zeros(vehicle.rotor_count)
        self.landed = bool(self.pos_ned_m[2] >= -1e-6)
        if self.landed:
            self.pos_ned_m[2] = 0.0
        alloc = vehicle.allocation_matrix()
        self._alloc_rows = [tuple(r) for r in alloc]  # 4 x n
        self._inertia = tuple(vehicle.inertia_kg_m2)
        self._drag = tuple(vehicle.drag_coeff_n_s_m)
        self._tau_m = vehicle.motor_time_constant_s
        self._mass = vehicle.mass_kg
        self._tmax = vehicle.rotor_max_thrust_n
        self._k = vehicle.thrust_model_factor
        self.thrust_n = 0.0

    def advance(
        self, controller, cmd, wind_ned_m_s: np.ndarray, dt_s: float, substeps: int
    ) -> None:
        """Advance dt_s in ``substeps`` equal substeps, running ``controller.update`` (the
        autopilot attitude loop) before each; wind (3,) NED is held over the period."""
        h = dt_s / substeps
        lag = 1.0 - math.exp(-h / self._tau_m)
        px, py, pz = (float(x) for x in self.pos_ned_m)
        vx, vy, vz = (float(x) for x in self.vel_ned_m_s)
        qw, qx, qy, qz = (float(x) for x in self.q_wxyz)
        wx, wy, wz = (float(x) for x in self.omega_frd_rad_s)
        ux, uy, uz = (float(x) for x in wind_ned_m_s)
        rotor = [float(x) for x in self.rotor_throttle]
        landed = self.landed
        m = self._mass
        c_lin, c_sq = self._tmax * (1.0 - self._k), self._tmax * self._k
        jx, jy, jz = self._inertia
        dx, dy, dz = self._drag
        _, r_tx, r_ty, r_tz = self._alloc_rows
        thrust_total = 0.0
        for _ in range(substeps):
            cmd_thr = controller.update((qw, qx, qy, qz), (wx, wy, wz), cmd, h, landed)
            f_total = tx = ty = tz = 0.0
            lagged = []
            for c, u, ax_i, ay_i, az_i in zip(cmd_thr, rotor, r_tx, r_ty, r_tz):
                u += (c - u) * lag  # first-order motor lag
                lagged.append(u)
                f = u * (c_lin + c_sq * u)  # thrust curve tmax ((1 - k) u + k u^2)
                f_total += f
                tx += ax_i * f
                ty += ay_i * f
                tz += az_i * f
            rotor = lagged
            thrust_total = f_total
            # rotation body->NED
            r00 = 1 - 2 * (qy * qy + qz * qz)
            r01 = 2 * (qx * qy - qw * qz)
            r02 = 2 * (qx * qz + qw * qy)
            r10 = 2 * (qx * qy + qw * qz)
            r11 = 1 - 2 * (qx * qx + qz * qz)
            r12 = 2 * (qy * qz - qw * qx)
            r20 = 2 * (qx * qz - qw * qy)
            r21 = 2 * (qy * qz + qw * qx)
            r22 = 1 - 2 * (qx * qx + qy * qy)
            ax_, ay_, az_ = vx - ux, vy - uy, vz - uz  # air-relative velocity, NED
            bx = -dx * (r00 * ax_ + r10 * ay_ + r20 * az_)
            by = -dy * (r01 * ax_ + r11 * ay_ + r21 * az_)
            bz = -dz * (r02 * ax_ + r12 * ay_ + r22 * az_) - f_total
            acc_x = (r00 * bx + r01 * by + r02 * bz) / m
            acc_y = (r10 * bx + r11 * by + r12 * bz) / m
            acc_z = (r20 * bx + r21 * by + r22 * bz) / m + GRAVITY_M_S2
            if landed and acc_z >= 0.0:
                # Resting on the ground: the ground reaction cancels everything.
                vx = vy = vz = wx = wy = wz = 0.0
                pz = 0.0
                qw, qx, qy, qz = _level(qw, qx, qy, qz)
                continue
            landed = False
            # Euler's equation: omega' = J^-1 (tau - omega x J omega)
            dwx = (tx - (wy * jz * wz - wz * jy * wy)) / jx
            dwy = (ty - (wz * jx * wx - wx * jz * wz)) / jy
            dwz = (tz - (wx * jy * wy - wy * jx * wx)) / jz
            nvx, nvy, nvz = vx + acc_x * h, vy + acc_y * h, vz + acc_z * h
            px += 0.5 * h * (vx + nvx)
            py += 0.5 * h * (vy + nvy)
            pz += 0.5 * h * (vz + nvz)
            vx, vy, vz = nvx, nvy, nvz
            wx, wy, wz = wx + dwx * h, wy + dwy * h, wz + dwz * h
            qw, qx, qy, qz = _integrate(qw, qx, qy, qz, wx, wy, wz, h)
            if pz >= 0.0:
                # Touch-down: the vertical speed is absorbed and the vehicle rests level.
                pz = 0.0
                landed = True
                vx = vy = vz = wx = wy = wz = 0.0
                qw, qx, qy, qz = _level(qw, qx, qy, qz)
        self.pos_ned_m = np.array([px, py, pz])
        self.vel_ned_m_s = np.array([vx, vy, vz])
        self.q_wxyz = np.array([qw, qx, qy, qz])
        self.omega_frd_rad_s = np.array([wx, wy, wz])
        self.rotor_throttle = np.array(rotor)
        self.landed = landed
        self.thrust_n = thrust_total


def _integrate(qw, qx, qy, qz, wx, wy, wz, h):
    """q (x) exp(omega h / 2), renormalized (plain floats)."""
    rate = math.sqrt(wx * wx + wy * wy + wz * wz)
    if rate < 1e-12:
        return qw, qx, qy, qz
    half = 0.5 * rate * h
    s = math.sin(half) / rate
    cw, cx, cy, cz = math.cos(half), wx * s, wy * s, wz * s
    nw = qw * cw - qx * cx - qy * cy - qz * cz
    nx = qw * cx + qx * cw + qy * cz - qz * cy
    ny = qw * cy - qx * cz + qy * cw + qz * cx
    nz = qw * cz + qx * cy - qy * cx + qz * cw
    inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return nw * inv, nx * inv, ny * inv, nz * inv


def _level(qw, qx, qy, qz):
    """Quaternion with the same yaw and zero roll/pitch."""
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)
