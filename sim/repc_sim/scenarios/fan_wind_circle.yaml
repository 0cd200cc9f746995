name: fan_wind_circle
description: >-
  Paper sect. 3.2.4: three laps of a horizontal circle at 2.0 m/s reference speed with a
  2.3 m/s velocity limit, through the wind of eight fans placed around the volume (about 6 m/s
  in front of each fan) plus turbulence.
duration_s: 40
vehicle: quadrotor_0p79kg
initial: {pos_ned_m: [1.5, 0.0, 0.0]}
environment:
  wind:
    turbulence: {sigma_m_s: 0.4, length_scale_m: 3.0, reference_speed_m_s: 2.0}
    fan_ring:
      count: 8
      radius_m: 3.0
      center_ned_m: [1.0, 0.0, -1.2]   # off the circle's centre: strong spatial variation
      aim_offset_deg: 10.0
      exit_speed_m_s: 6.0
      fan_radius_m: 0.4
      decay_length_m: 1.0
      spread: 0.08
sensors:
  source: mocap
mission:
  takeoff_alt_m: 1.2
  reference:
    type: circle
    center_ned_m: [0.0, 0.0, -1.2]
    radius_m: 1.5
    plane: xy
    speed_m_s: 2.0
    laps: 3
constraints:
  vel_max_m_s: [2.3, 2.3, 2.3]
  alpha: 0.001
