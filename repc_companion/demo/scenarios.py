"""The companion's side of each bundled SITL scenario (mission, constraints, vehicle,
adaptation), merged over the embedded defaults. The plant (``repc-sim``) holds the physics,
sensors and wind of the same scenario name; the two programs share only the wire and these
numbers, which mirror ``sim/repc_sim/scenarios/<name>.yaml``."""

from __future__ import annotations

_LINEAR = {"type": "waypoint_laps", "a_ned_m": [0.0, -1.8, -1.0], "b_ned_m": [0.0, 1.8, -1.0],
           "laps": 5, "peak_speed_m_s": 2.7, "accel_m_s2": 2.0}

SCENARIOS: dict[str, dict] = {
    "hover": {
        "mission": {"type": "hover", "pos_ned_m": [0.0, 0.0, -1.0], "duration_s": 20.0},
        "constraints": {"vel_max_m_s": [1.0, 1.0, 1.0]},
    },
    "linear_noise": {
        "mission": _LINEAR,
        "constraints": {"vel_max_m_s": [2.0, 2.0, 1.0]},
    },
    "aggressive_linear": {
        "mission": {**_LINEAR, "peak_speed_m_s": 3.6, "accel_m_s2": 5.0},
        "constraints": {"vel_max_m_s": [3.0, 3.0, 1.0]},
    },
    "crosswind_linear": {
        "mission": _LINEAR,
        "constraints": {"vel_max_m_s": [2.0, 2.0, 1.0]},
    },
    "vertical_circle_noise_low": {
        "mission": {"type": "circle", "center_ned_m": [0.0, 0.0, -1.6], "radius_m": 1.0,
                    "speed_m_s": 1.2, "laps": 4, "plane": "vertical", "ramp_s": 1.0},
        "constraints": {"vel_max_m_s": [1.0, 1.0, 1.0]},
    },
    "fan_wind_circle": {
        "mission": {"type": "circle", "center_ned_m": [0.0, 0.0, -1.2], "radius_m": 1.5,
                    "speed_m_s": 2.0, "laps": 3, "plane": "horizontal", "ramp_s": 1.0},
        "constraints": {"vel_max_m_s": [2.3, 2.3, 2.3]},
        "adaptation": {"kind": "issgpr"},
    },
    "hexarotor_vo": {
        "vehicle": {"params": "hexarotor_3_46kg"},
        "mission": {"type": "waypoint_laps", "a_ned_m": [-2.0, 0.0, -1.0],
                    "b_ned_m": [2.0, 0.0, -3.0], "laps": 4, "peak_speed_m_s": 1.5,
                    "accel_m_s2": 2.0},
        "constraints": {"vel_max_m_s": [1.2, 1.2, 0.8]},
        "controller": {"alpha": 0.01},
    },
}

#: The embedded defaults of the demo (no file needed): bundled plant on loopback, PX4 flavour,
#: Zenoh in peer mode on loopback (no router).
DEFAULTS: dict = {
    "vehicle": {"id": "sitl1", "params": "quadrotor_0_79kg"},
    # V's floors at the bundled position sources' accuracy (motion capture 2 mm; VO from
    # 1 cm and 2 cm/s, sim/repc_sim/scenario.py): the floor is what the measurement never
    # beats (link/measurement_noise.py), so the sources' reported noise shows in V.
    "link": {"url": "udpin:127.0.0.1:14540",
             "noise": {"sigma_pos_best_m": 0.002, "sigma_vel_best_m_s": 0.02}},
    "controller": {"mode": "robust-epc"},
    "adaptation": {"kind": "lwpr"},
    "supervisor": {"autopilot": "px4", "handback_mode": "land", "state_timeout_s": 0.5},
    "telemetry": {"mode": "peer"},
    "loop": {"rate_hz": 100, "trigger": "state"},
}
