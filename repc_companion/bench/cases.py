"""The benchmark's closed-loop cases: a model, controller settings, a reference, and the
estimate uncertainty the plant's estimator would report (a pure-Python plant, no MAVLink)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from repc_companion.control.constraints import Polytope
from repc_companion.control.settings import EPCSettings
from repc_companion.mission import Circle, WaypointLaps
from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslational, SkidSteer
from repc_companion.vehicle.base import DynamicsModel

DT_S = 0.01


@dataclass
class Case:
    """One closed-loop benchmark case.

    reference(t_s, N) -> (N, n) absolute reference r_1..r_N; lap(t_s) -> int;
    estimate_sigma(x) -> (n,) standard deviations of the estimate error at true state x.
    """

    name: str
    model: DynamicsModel
    settings: EPCSettings
    x0: np.ndarray
    duration_s: float
    reference: Callable
    lap: Callable
    estimate_sigma: Callable
    process_sigma: np.ndarray


def _quad_settings(v_max_m_s: float, horizon: int = 25) -> EPCSettings:
    params = QUADROTOR_0_79KG
    lo, hi = params.input_bounds_ned_m_s2()
    xc = Polytope.box(6, {3: (-v_max_m_s, v_max_m_s), 4: (-v_max_m_s, v_max_m_s),
                          5: (-1.5, 1.5)},
                      labels=("pn", "pe", "pd", "vn", "ve", "vd"))
    uc = Polytope.box(3, {i: (lo[i], hi[i]) for i in range(3)}, labels=("un", "ue", "ud"))
    sigma_a = 0.5  # m/s^2 unmodelled acceleration per period
    w = np.diag([1e-10] * 3 + [(sigma_a * DT_S) ** 2] * 3)
    return EPCSettings(n=6, m=3, state_constraints=xc, input_constraints=uc,
                       q=[10, 10, 10, 1, 1, 1], r=[0.05] * 3, horizon=horizon, dt_s=DT_S,
                       process_noise=w, meas_matrix=np.eye(6)[:3], meas_noise=0.01 ** 2)


def _quad_sigma_noise_band(x):
    """The paper's sect. 3.2.2 injection: sigma 0.03 m while |y| < 0.5 m."""
    noisy = abs(x[1]) < 0.5
    sp = 0.03 if noisy else 0.005
    sv = 0.06 if noisy else 0.01
    return np.array([sp, sp, sp, sv, sv, sv])


def quadrotor_linear(laps: int = 5) -> Case:
    """5 laps between two waypoints 3.6 m apart, 2.7 m/s peak reference, |v| <= 2.0 m/s."""
    mission = WaypointLaps(a_ned_m=(0.0, -1.8, -1.0), b_ned_m=(0.0, 1.8, -1.0), laps=laps,
                           peak_speed_m_s=2.7, accel_m_s2=4.0)
    x0 = np.array([0.0, -1.8, -1.0, 0.0, 0.0, 0.0])
    return Case("quadrotor_linear", QuadrotorTranslational(QUADROTOR_0_79KG),
                _quad_settings(2.0), x0, mission.duration_s + 1.0,
                lambda t, N: mission.horizon(t, DT_S, N), mission.lap_index,
                _quad_sigma_noise_band, np.array([0.0] * 3 + [0.5 * DT_S] * 3))


def quadrotor_circle(laps: int = 3) -> Case:
    """A horizontal circle flown faster (2.6 m/s) than the per-axis limit (2.0 m/s)."""
    mission = Circle(center_ned_m=(0.0, 0.0, -1.5), radius_m=1.5, speed_m_s=2.6, laps=laps,
                     plane="horizontal", ramp_s=1.0)
    x0 = mission.horizon(-DT_S, DT_S, 1)[0]
    return Case("quadrotor_circle", QuadrotorTranslational(QUADROTOR_0_79KG),
                _quad_settings(2.0), x0, mission.duration_s + 1.0,
                lambda t, N: mission.horizon(t, DT_S, N), mission.lap_index,
                _quad_sigma_noise_band, np.array([0.0] * 3 + [0.5 * DT_S] * 3))


def _hallway(model: SkidSteer, v_ref_m_s: float, length_m: float):
    """A 17.5 m hallway path with two S-bends, driven at ``v_ref_m_s``; states (x, y, theta,
    w_l, w_r) from the path's heading and curvature."""
    def path(t):
        s = np.clip(v_ref_m_s * t, 0.0, length_m)
        x = s
        y = 0.8 * np.sin(2 * np.pi * s / (length_m / 2))
        dy = 0.8 * 2 * np.pi / (length_m / 2) * np.cos(2 * np.pi * s / (length_m / 2))
        ddy = -0.8 * (2 * np.pi / (length_m / 2)) ** 2 * np.sin(2 * np.pi * s / (length_m / 2))
        theta = np.arctan(dy)
        curv = ddy / (1 + dy ** 2) ** 1.5
        moving = (v_ref_m_s * t < length_m).astype(float)
        speed = v_ref_m_s * np.sqrt(1 + dy ** 2) * moving
        # x advances at v_ref; the along-path speed is larger on the bends.
        omega = speed * curv
        wl, wr = model.wheel_speeds(speed, omega)
        return np.stack([x, y, theta, wl, wr], axis=-1)
    return path


def ground_robot(laps: int = 1) -> Case:
    """The paper's skid-steer robot (eq. 22), N = 10, |v| <= 1.0 m/s, reference up to 1.25."""
    model = SkidSteer()
    path = _hallway(model, 1.0, 17.5)
    duration = 17.5 / 1.0 + 1.0
    G, g = model.longitudinal_velocity_rows(-1.0, 1.0)
    xc = Polytope(G, g, ("v<=", "v>="))
    uc = Polytope.box(2, {0: (-1.5, 1.5), 1: (-1.5, 1.5)}, labels=("v_des", "omega_des"))
    w = np.diag([1e-8, 1e-8, 1e-8, 1e-4, 1e-4])
    s = EPCSettings(n=5, m=2, state_constraints=xc, input_constraints=uc,
                    q=[20, 20, 5, 0.01, 0.01], r=[0.5, 0.5], horizon=10, dt_s=DT_S,
                    process_noise=w, meas_matrix=np.eye(5)[3:], meas_noise=0.05 ** 2)
    x0 = path(np.array([0.0]))[0]

    def sigma(x):
        return np.array([0.02, 0.02, 0.01, 0.05, 0.05])

    return Case("ground_robot", model, s, x0, duration * laps,
                lambda t, N: path(t + DT_S * np.arange(1, N + 1)),
                lambda t: 0, sigma, np.sqrt(np.diag(w)))


CASES = {"quadrotor_linear": quadrotor_linear, "quadrotor_circle": quadrotor_circle,
         "ground_robot": ground_robot}
