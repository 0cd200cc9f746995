# Flight configuration: Jetson companion <-> PX4 over the TELEM2 UART, Robust EPC at 100 Hz.
# Installed as /etc/repc-companion/config.yaml for systemd/repc-companion.service
# (`repc-companion check-config configs/companion_px4.yaml` validates it).
#
# PX4 side (parameters): MAV_1_CONFIG = TELEM 2, MAV_1_MODE = Onboard, SER_TEL2_BAUD = 921600,
# MAV_1_RATE = 0 (as fast as the link allows), COM_OF_LOSS_T = 1.0 s, COM_OBL_RC_ACT (what PX4
# does when our setpoints stop). The daemon asks for ODOMETRY at link.odometry_rate_hz itself.
vehicle:
  id: jetson1
  params: quadrotor_0_79kg
  hover_throttle: 0.6          # PX4 MPC_THR_HOVER of this airframe (measure it in a hover)
  thr_mdl_fac: 0.5             # PX4 THR_MDL_FAC, as set there (0 linear, 1 quadratic)
  yaw_deg: 0.0
link:
  # Jetson Orin/Xavier 40-pin header UART. pymavlink's "DEVICE,BAUD" form; the daemon's user
  # needs the dialout group (the unit's SupplementaryGroups) and pyserial installed.
  url: /dev/ttyTHS1,921600
  source_system: 1             # the autopilot's system id (PX4 accepts our setpoints)
  source_component: 191        # MAV_COMP_ID_ONBOARD_COMPUTER
  odometry_rate_hz: 100
  # V (the measurement noise of the belief propagation) from the VIO's own report when the
  # daemon sees it on this link (component 197, the autopilot's system; e.g. the VIO runs on
  # this computer and a MAVLink router copies its stream here): its ODOMETRY, or its
  # VISION_POSITION_ESTIMATE (+ VISION_SPEED_ESTIMATE) with their covariances filled in.
  # Else from the autopilot's covariance. 0: off. Its floors: link.noise (sigma_pos_best_m, sigma_vel_best_m_s).
  vo_component_id: 197
  # vo_system_id: 1            # the bridge's own MAVLink system, if not the autopilot's
  vo_max_age_s: 0.2
  # signing_key: /etc/repc-companion/mavlink_signing.key   # 32 bytes, raw or hex
controller:
  mode: robust-epc
  horizon: 25
  q: [10, 10, 10, 1, 1, 1]
  r: [0.05, 0.05, 0.05]
  alpha: 0.001
  capacity: 300
constraints:
  vel_max_m_s: [2.0, 2.0, 1.5]
adaptation:
  kind: lwpr
  lowpass_cutoff_hz: 2.0
mission:
  type: waypoint_laps
  a_ned_m: [0.0, -1.8, -1.0]
  b_ned_m: [0.0, 1.8, -1.0]
  laps: 5
  peak_speed_m_s: 2.7
  accel_m_s2: 2.0
takeoff:
  climb_speed_m_s: 0.8
  accel_m_s2: 0.5
  hover_s: 1.0
supervisor:
  autopilot: px4               # OFFBOARD (custom main mode 6)
  prestream_s: 1.2             # PX4 needs > 1 s of setpoints before it accepts OFFBOARD
  state_timeout_s: 0.2
  stale_hold_s: 1.0            # hand-back requested <= 1.2 s (+ one cycle) after state loss
  handback_mode: land          # or hold (AUTO.LOITER)
  tracking_error_max_m: 3.0    # estimate this far from the reference for
  tracking_lost_s: 1.0         # this long: hand back (tracking_lost); inf: off
  heartbeat_timeout_s: 3.0
  param_check: require         # COM_OF_LOSS_T read and reported before OFFBOARD (warn if > 1 s)
telemetry:
  mode: peer
  # A ground station on the network: add e.g. "tcp/0.0.0.0:7447" (and TLS via json5_overrides).
  listen_endpoints: ["tcp/127.0.0.1:7447"]
persistence:
  state_dir: /var/lib/repc-companion   # systemd StateDirectory=repc-companion
  save_after_change_s: 1      # a new or evicted entry is on disk this soon (a crash loses no more)
  save_period_s: 30          # importances and hit counts
log:
  path: /var/log/repc-companion/flight.mcap   # systemd LogsDirectory; null disables
  keep: 20                     # earlier flights' logs kept beside it as flight-<UTC time>.mcap
  flush_period_s: 1.0          # written out this often: what a crash of the daemon can lose
  fsync_period_s: 5.0          # fsynced this often: what a power loss can lose
loop:
  rate_hz: 100
  trigger: state               # a cycle per ODOMETRY sample (requested at rate_hz): least latency
  state_timeout_s: 0.015       # no sample for 1.5 periods: the cycle runs anyway (fallback)
  start: on_arm                # nothing is commanded until the pilot arms (safe at boot)
  deadline_miss_ms: 5.0
  realtime_priority: 0         # 0: the unit's CPUSchedulingPolicy=fifo applies; 1-49 outside systemd
  quiet_guard_ms: 1.5          # telemetry/log threads pause this long before a sample is due
  exit_when_done: true         # the unit's Restart=on-failure does not restart a clean exit
