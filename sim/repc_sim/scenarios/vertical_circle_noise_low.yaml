name: vertical_circle_noise_low
description: >-
  Paper sect. 3.2.3: a vertical circle (y-z plane) with Gaussian noise sigma 0.03 m injected
  into the motion-capture position while the vehicle is below 1 m altitude.
duration_s: 40
vehicle: quadrotor_0p79kg
initial: {pos_ned_m: [0.0, 1.0, 0.0]}
sensors:
  source: mocap
  noise_regions:
    - {coord: altitude, max_m: 1.0, sigma_m: 0.03}
mission:
  takeoff_alt_m: 1.6
  reference:
    type: circle
    center_ned_m: [0.0, 0.0, -1.6]
    radius_m: 1.0
    plane: yz
    speed_m_s: 1.2
    laps: 4
constraints:
  vel_max_m_s: [1.0, 1.0, 1.0]
  alpha: 0.001
