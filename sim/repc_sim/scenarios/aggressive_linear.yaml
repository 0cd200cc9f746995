name: aggressive_linear
description: >-
  Paper sect. 3.2.4: the high-speed back-and-forth trajectory, peak reference speed 3.6 m/s
  between two waypoints 3.6 m apart.
duration_s: 45
vehicle: quadrotor_0p79kg
initial: {pos_ned_m: [0.0, -1.8, 0.0]}
sensors:
  source: mocap
mission:
  takeoff_alt_m: 1.0
  reference:
    type: waypoint_laps
    start_ned_m: [0.0, -1.8, -1.0]
    end_ned_m: [0.0, 1.8, -1.0]
    peak_speed_m_s: 3.6
    laps: 5
constraints:
  vel_max_m_s: [3.0, 3.0, 1.0]
  alpha: 0.001
