name: hexarotor_vo
description: >-
  Paper sect. 3.4: the 3.46 kg hexarotor on visual odometry whose position and velocity noise
  grow with speed and altitude (reported as quality and covariance), flying smooth linear
  segments at varying altitude.
duration_s: 60
vehicle: hexarotor_3p46kg
initial: {pos_ned_m: [-2.0, 0.0, 0.0]}
sensors:
  source: vo
  source_rate_hz: 50
  vo:
    pos_sigma_m: 0.01
    pos_per_altitude: 0.01
    vel_sigma_m_s: 0.02
    vel_per_speed: 0.05
    vel_per_altitude_1_s: 0.03
    sigma_vel_at_zero_quality_m_s: 0.4
mission:
  takeoff_alt_m: 1.0
  reference:
    type: waypoint_laps
    start_ned_m: [-2.0, 0.0, -1.0]
    end_ned_m: [2.0, 0.0, -3.0]
    peak_speed_m_s: 1.5
    laps: 4
constraints:
  vel_max_m_s: [1.2, 1.2, 0.8]
  alpha: 0.01
