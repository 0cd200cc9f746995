name: hover
description: >-
  The 0.79 kg quadrotor on the ground at idle (disarmed, AUTO.LOITER), waiting for a companion.
duration_s: 60
vehicle: quadrotor_0p79kg
sensors:
  source: mocap
mission:
  takeoff_alt_m: 1.0
  reference: {type: hold, pos_ned_m: [0.0, 0.0, -1.0], duration_s: 30.0}
constraints:
  vel_max_m_s: [1.0, 1.0, 1.0]
