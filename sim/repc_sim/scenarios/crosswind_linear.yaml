name: crosswind_linear
description: >-
  Paper sect. 3.2.1: five laps between two waypoints 3.6 m apart (along y) with a 6 m/s wind
  orthogonal to the path (along x), plus light turbulence.
duration_s: 60
vehicle: quadrotor_0p79kg
initial: {pos_ned_m: [0.0, -1.8, 0.0]}
environment:
  wind:
    constant_ned_m_s: [6.0, 0.0, 0.0]
    turbulence: {sigma_m_s: 0.3, length_scale_m: 5.0, reference_speed_m_s: 6.0}
sensors:
  source: mocap
mission:
  takeoff_alt_m: 1.0
  reference:
    type: waypoint_laps
    start_ned_m: [0.0, -1.8, -1.0]
    end_ned_m: [0.0, 1.8, -1.0]
    peak_speed_m_s: 2.7
    laps: 5
constraints:
  vel_max_m_s: [2.0, 2.0, 1.0]
  alpha: 0.001
