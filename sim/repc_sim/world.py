"""The simulated world without any I/O: rigid body + autopilot attitude loop (500 Hz
substeps), wind, sensors, estimator and the autopilot's mode logic, advanced one control
period (10 ms) per :meth:`World.step`. Deterministic for a seed.
"""

from __future__ import annotations

import math

import numpy as np

from repc_sim.attitude_control import AttitudeCommand, AttitudeController
from repc_sim.autopilot import Autopilot
from repc_sim.estimator import NavEstimator
from repc_sim.flavours import FLAVOURS
from repc_sim.frames import quat_from_euler
from repc_sim.params import default_params, with_overrides
from repc_sim.rigid_body import MultirotorBody
from repc_sim.scenario import Scenario
from repc_sim.sensors import Imu, Measurement, MocapSource, NoiseRegion, VisualOdometry
from repc_sim.wind import Fan, FanField, Turbulence, WindModel, fan_ring

CONTROL_DT_S = 0.01
_TRIU6 = np.triu_indices(6)
SUBSTEPS = 5  # 500 Hz physics


def build_wind(scn: Scenario, rng: np.random.Generator) -> WindModel:
    """Wind model of a scenario (constant + turbulence + explicit fans + fan ring)."""
    w = scn.environment.wind
    fans = [
        Fan(
            np.array(f.pos_ned_m),
            np.array(f.axis_ned) / np.linalg.norm(f.axis_ned),
            f.exit_speed_m_s,
            f.radius_m,
            f.decay_length_m,
            f.spread,
        )
        for f in w.fans
    ]
    if w.fan_ring is not None:
        r = w.fan_ring
        fans += fan_ring(
            r.count,
            r.radius_m,
            np.array(r.center_ned_m),
            r.aim_offset_deg,
            r.exit_speed_m_s,
            r.fan_radius_m,
            r.decay_length_m,
            r.spread,
        )
    t = w.turbulence
    turb = Turbulence(t.sigma_m_s, t.length_scale_m / t.reference_speed_m_s, rng)
    return WindModel(np.array(w.constant_ned_m_s), turb, FanField(fans))


class World:
    """See module docstring.

    Parameters
    ----------
    scenario : validated scenario. flavour : 'px4' or 'ardupilot'. seed : RNG seed.
    params : autopilot parameters set before the flight (name -> value), over the defaults.
    """

    def __init__(self, scenario: Scenario, flavour: str, seed: int,
                 params: dict[str, float] | None = None):
        self.scenario = scenario
        self.vehicle = scenario.vehicle
        rng = np.random.default_rng(seed)
        # Independent streams so that e.g. turbulence does not change the sensor noise draws.
        r_wind, r_imu, r_src = (np.random.default_rng(s) for s in rng.integers(0, 2**63, 3))
        self.dt_s = CONTROL_DT_S
        self.t_s = 0.0
        self.step_index = 0
        q0 = quat_from_euler(0.0, 0.0, scenario.initial.yaw_rad)
        self.body = MultirotorBody(self.vehicle, np.array(scenario.initial.pos_ned_m), q0)
        self.att_ctl = AttitudeController(self.vehicle)
        self.wind = build_wind(scenario, r_wind)
        self.wind_ned_m_s = np.zeros(3)
        sens = scenario.sensors
        regions = tuple(
            NoiseRegion(r.coord, r.min_m, r.max_m, r.sigma_m) for r in sens.noise_regions
        )
        imu = sens.imu
        self.imu = Imu(imu.accel_noise_m_s2, imu.bias_init_sigma_m_s2, imu.bias_walk_m_s2, r_imu)
        if sens.source == "mocap":
            self.source: MocapSource | VisualOdometry = MocapSource(
                sens.mocap.sigma_m, regions, r_src
            )
        else:
            vo = sens.vo
            self.source = VisualOdometry(
                vo.pos_sigma_m,
                vo.pos_per_altitude,
                vo.vel_sigma_m_s,
                vo.vel_per_speed,
                vo.vel_per_altitude_1_s,
                vo.sigma_vel_at_zero_quality_m_s,
                regions,
                r_src,
            )
        self.source_every = max(1, round(1.0 / (sens.source_rate_hz * CONTROL_DT_S)))
        first = self.source.measure(self.body.pos_ned_m, self.body.vel_ned_m_s)
        self.last_meas: Measurement = first
        self.last_meas_step = 0  # step_index at which last_meas was taken (t = step * dt)
        self.estimator = NavEstimator(
            CONTROL_DT_S,
            imu.accel_noise_m_s2,
            imu.bias_walk_m_s2,
            imu.bias_init_sigma_m_s2,
            first.z[:3],
            math.sqrt(float(first.var[0])),
            0.01,
        )
        self.flavour = FLAVOURS[flavour]
        ap = scenario.autopilot
        hover = (
            ap.hover_throttle if ap.hover_throttle is not None else self.vehicle.hover_throttle()
        )
        params = with_overrides(default_params(flavour, ap), params, flavour)
        self.autopilot = Autopilot(ap, self.flavour, hover, params=params)
        self.autopilot.observe(self.estimator.pos_ned_m, self.body.q_wxyz, self.body.landed)
        self.command = AttitudeCommand(None, np.zeros(3), 0.0, motors_off=True)
        self.accel_meas_ned_m_s2 = np.zeros(3)

    def step(self) -> None:
        """Advance one control period: autopilot logic, 5 physics substeps, IMU + estimator."""
        b = self.body
        est = self.estimator
        self.command = self.autopilot.update(
            self.t_s, self.dt_s, est.pos_ned_m, est.vel_ned_m_s, b.q_wxyz, b.landed
        )
        self.wind_ned_m_s = self.wind.step(b.pos_ned_m, self.dt_s)
        v_start = b.vel_ned_m_s.copy()
        b.advance(self.att_ctl, self.command, self.wind_ned_m_s, self.dt_s, SUBSTEPS)
        self.t_s = (self.step_index + 1) * self.dt_s
        self.step_index += 1
        self.accel_meas_ned_m_s2 = self.imu.measure(v_start, b.vel_ned_m_s, self.dt_s)
        est.predict(self.accel_meas_ned_m_s2)
        if self.step_index % self.source_every == 0:
            self.last_meas = self.source.measure(b.pos_ned_m, b.vel_ned_m_s)
            self.last_meas_step = self.step_index
            est.update(self.last_meas)

    @property
    def pos_sigma_in_force_m(self) -> float:
        """Position measurement sigma in force now (m)."""
        return math.sqrt(float(self.last_meas.var[0]))

    @property
    def vel_sigma_in_force_m_s(self) -> list[float] | None:
        """VO velocity sigma per axis (m/s), None for mocap."""
        if self.last_meas.var.shape[0] < 6:
            return None
        return [math.sqrt(float(v)) for v in self.last_meas.var[3:6]]

    def truth_record(self) -> dict:
        """The truth-log message of this instant (schema in docs/sim.md)."""
        b = self.body
        ap = self.autopilot
        est = self.estimator
        cov = est.cov_pv
        sp = ap.setpoint
        return {
            "t_s": round(self.t_s, 6),
            "pos_ned_m": b.pos_ned_m.tolist(),
            "vel_ned_m_s": b.vel_ned_m_s.tolist(),
            "q_wxyz": b.q_wxyz.tolist(),
            "omega_frd_rad_s": b.omega_frd_rad_s.tolist(),
            "thrust_n": b.thrust_n,
            "wind_ned_m_s": self.wind_ned_m_s.tolist(),
            "pos_noise_sigma_m": self.pos_sigma_in_force_m,
            "vel_noise_sigma_m_s": self.vel_sigma_in_force_m_s,
            "source_quality": self.last_meas.quality,
            "est_pos_ned_m": est.pos_ned_m.tolist(),
            "est_vel_ned_m_s": est.vel_ned_m_s.tolist(),
            "est_cov_pv_triu": cov[_TRIU6].tolist(),
            "mode": ap.mode.name,
            "custom_mode": ap.mode.custom_mode,
            "armed": bool(ap.armed),
            "landed": bool(b.landed),
            "setpoint": {
                "q_wxyz": None if sp.q_wxyz is None else sp.q_wxyz.tolist(),
                "thrust": sp.thrust,
                "age_s": None if not math.isfinite(sp.t_s) else round(self.t_s - sp.t_s, 6),
            },
        }
