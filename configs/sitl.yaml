# The bundled demo: the companion against the repc-sim plant on loopback (PX4 flavour).
# `repc-companion demo` starts the plant itself; `repc-companion run --config configs/sitl.yaml`
# flies against a plant you started yourself (`repc-sim --scenario linear_noise --lockstep`).
vehicle:
  id: sitl1
  params: quadrotor_0_79kg
  hover_throttle: 0.6        # the thrust curve: T = T_max (a s + (1 - a) s^2), T(hover) = m g
  thr_mdl_fac: 0.5           # PX4 THR_MDL_FAC (quadratic share: 0 linear, 1 quadratic)
  yaw_deg: 0.0
link:
  url: udpin:127.0.0.1:14540 # the plant sends to this port (repc-sim default udpout:127.0.0.1:14540)
  source_system: 1
  # V's floors at the bundled plant's position sources' accuracy (mocap 2 mm; VO from 1 cm and
  # 2 cm/s); on a vehicle, set them to your VIO's (configs/companion_px4.yaml keeps 2 cm, 5 cm/s)
  noise: {sigma_pos_best_m: 0.002, sigma_vel_best_m_s: 0.02}
  vo_component_id: 197       # the position source's own report gives V (0: off)
controller:
  mode: robust-epc           # robust-epc | epc | rmpc | fixed-bound | reactive
  horizon: 25
  q: [10, 10, 10, 1, 1, 1]
  r: [0.05, 0.05, 0.05]
  alpha: 0.001
  capacity: 300
constraints:
  vel_max_m_s: [2.0, 2.0, 1.5]
adaptation:
  kind: lwpr                 # none | observer | lwpr | issgpr
  lowpass_cutoff_hz: 2.0
mission:                     # flown after a climb from where the vehicle stands (takeoff)
  type: waypoint_laps
  a_ned_m: [0.0, -1.8, -1.0]
  b_ned_m: [0.0, 1.8, -1.0]
  laps: 5
  peak_speed_m_s: 2.7
  accel_m_s2: 4.0
takeoff:
  climb_speed_m_s: 0.8
  accel_m_s2: 0.5
  hover_s: 1.0
supervisor:
  autopilot: px4
  handback_mode: land
telemetry:
  mode: peer
  listen_endpoints: ["tcp/127.0.0.1:7447"]
persistence:
  state_dir: ./state
  save_after_change_s: 1      # a new or evicted entry is on disk this soon (a crash loses no more)
  save_period_s: 30          # importances and hit counts
log:
  path: null
loop:
  rate_hz: 100
  trigger: state
  state_timeout_s: 0.25       # lockstep (the header's repc-sim): each setpoint steps the plant; 0.015 against a real-time plant
