name: linear_noise
description: >-
  Paper sect. 3.2.2: five laps between two waypoints 3.6 m apart (along y, crossing y = 0 at
  peak speed), peak reference speed 2.7 m/s, Gaussian noise sigma 0.03 m injected into the
  motion-capture position while |y| < 0.5 m.
duration_s: 60
vehicle: quadrotor_0p79kg
initial: {pos_ned_m: [0.0, -1.8, 0.0]}
sensors:
  source: mocap
  noise_regions:
    - {coord: y, min_m: -0.5, max_m: 0.5, sigma_m: 0.03}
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
