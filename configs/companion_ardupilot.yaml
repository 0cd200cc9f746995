# Flight configuration: companion <-> ArduPilot Copter (GUIDED_NOGPS) over a UART.
# `repc-companion check-config configs/companion_ardupilot.yaml` validates it.
#
# ArduPilot side (parameters), REQUIRED:
#   GUID_OPTIONS bit 3 set (value 8, "SetAttitudeTarget interprets Thrust As Thrust"). The daemon
#     sends SET_ATTITUDE_TARGET.thrust as the normalized collective throttle from the thrust
#     curve below. With the default GUID_OPTIONS = 0, GUIDED_NOGPS reads `thrust` as a CLIMB
#     RATE (0.5 = hold altitude): a hover throttle of 0.6 would then climb at 0.2 * PILOT_SPEED_UP
#     and the controller would fight a different actuator model. The daemon does not read or set
#     GUID_OPTIONS: set it before flying.
#   GUID_TIMEOUT (3 s default): ArduPilot levels and holds altitude when setpoints stop.
#   SERIALn_PROTOCOL = 2 (MAVLink 2), SERIALn_BAUD = 921 (921600) on the companion's port.
#   MOT_THST_HOVER / MOT_THST_EXPO: use them for vehicle.hover_throttle / thr_mdl_fac.
#
#   Stream rates: the daemon asks with SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED at
#     link.odometry_rate_hz, ATTITUDE_QUATERNION and EKF_STATUS_REPORT at the rates below.
#   EK3_SRC1_POSXY / VELXY / POSZ / YAW = 6 (ExternalNAV) for a VO source (VISION_POSITION_ESTIMATE
#     or ODOMETRY into the autopilot); VISO_TYPE set; VISO_POS_M_NSE / VISO_VEL_M_NSE match the
#     floors below.
#
# State: ArduPilot streams no ODOMETRY. With link.state_source auto (ardupilot) the daemon
# assembles the controller's state from LOCAL_POSITION_NED (the state message), the newest
# ATTITUDE_QUATERNION and EKF_STATUS_REPORT (+ LOCAL_POSITION_NED_COV when requested and fresh);
# see repc_companion/link/state_source.py for the mapping and README "Flying ArduPilot".
vehicle:
  id: copter1
  params: quadrotor_0_79kg
  hover_throttle: 0.6          # MOT_THST_HOVER
  thr_mdl_fac: 0.5             # MOT_THST_EXPO, as set there (0 linear, 1 quadratic)
  yaw_deg: 0.0
link:
  url: /dev/ttyTHS1,921600     # pymavlink "DEVICE,BAUD"; needs pyserial and the dialout group
  source_system: 1
  source_component: 191
  odometry_rate_hz: 100        # LOCAL_POSITION_NED rate (the state message of this source)
  # V (the measurement noise of the belief propagation) from the VIO's own report when the
  # daemon sees it on this link (component 197, the autopilot's system; e.g. the VIO runs on
  # this computer and a MAVLink router copies its stream here): its ODOMETRY, or its
  # VISION_POSITION_ESTIMATE (+ VISION_SPEED_ESTIMATE) with their covariances filled in.
  # Else from the autopilot's covariance. 0: off. Its floors: link.noise (sigma_pos_best_m, sigma_vel_best_m_s).
  vo_component_id: 197
  # vo_system_id: 1            # the bridge's own MAVLink system, if not the autopilot's
  vo_max_age_s: 0.2
  state_source: auto           # auto -> local_position for ardupilot (odometry for px4)
  local_position:
    # EKF_STATUS_REPORT normalized value (sqrt of the innovation test ratio, 1.0 = at the gate)
    # -> sigma = max(floor, value * gate sigma). Conservative: a value at the gate means 0.5 m.
    ekf_vel_gate_sigma_m_s: 0.5
    ekf_pos_horiz_gate_sigma_m: 0.5
    ekf_pos_vert_gate_sigma_m: 0.5
    ekf_vel_sigma_floor_m_s: 0.05  # >= the VO velocity noise (VISO_VEL_M_NSE)
    ekf_pos_sigma_floor_m: 0.03    # >= the VO position noise (VISO_POS_M_NSE)
    ekf_max_normalized: 1.0        # above: the EKF rejects that measurement -> covariance unusable
    ekf_max_age_s: 1.0             # EKF_STATUS_REPORT older than this (receive time) -> unusable
    attitude_max_age_s: 0.1        # ATTITUDE_QUATERNION older than this (time_boot_ms) -> q NaN
    reset_jump_m: 0.5              # jump off the constant-velocity prediction -> synthetic reset
    attitude_rate_hz: 50
    ekf_status_rate_hz: 10
    cov_rate_hz: 0                 # LOCAL_POSITION_NED_COV: not streamed by ArduPilot (0 = not asked)
    cov_max_age_s: 0.1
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
  lowpass_cutoff_hz: 2.0       # the z-axis disturbance estimate also absorbs a wrong hover throttle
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
  autopilot: ardupilot         # GUIDED_NOGPS = Copter mode 20 (DO_SET_MODE param2 = 20)
  prestream_s: 0.5             # GUIDED_NOGPS needs no prior stream (PX4's > 1 s rule not applied)
  state_timeout_s: 0.2
  stale_hold_s: 1.0
  # Hand-back: "land" sends MAV_CMD_NAV_LAND (Copter switches to LAND); "hold" sends
  # DO_SET_MODE ALT_HOLD (2): LOITER needs a position source a GPS-denied vehicle may lack.
  handback_mode: land
  tracking_error_max_m: 3.0    # estimate this far from the reference for
  tracking_lost_s: 1.0         # this long: hand back (tracking_lost); inf: off
  heartbeat_timeout_s: 3.0
  # Preflight: GUID_OPTIONS is read after discovery (PARAM_REQUEST_READ, 1 + param_retries tries
  # param_timeout_s apart); without bit 3 (8) the daemon refuses to fly (thrust would be read as
  # a climb rate). require: no answer -> refuse; warn: no answer -> error event, fly; off: skip.
  param_check: require
  param_timeout_s: 1.0
  param_retries: 2
telemetry:
  mode: peer
  listen_endpoints: ["tcp/127.0.0.1:7447"]
persistence:
  state_dir: /var/lib/repc-companion
  save_after_change_s: 1      # a new or evicted entry is on disk this soon (a crash loses no more)
  save_period_s: 30          # importances and hit counts
log:
  path: /var/log/repc-companion/flight.mcap
  keep: 20                     # earlier flights' logs kept beside it as flight-<UTC time>.mcap
  flush_period_s: 1.0          # written out this often: what a crash of the daemon can lose
  fsync_period_s: 5.0          # fsynced this often: what a power loss can lose
loop:
  rate_hz: 100
  trigger: deadline
  start: on_arm                # nothing is commanded until the pilot arms (safe at boot)
  deadline_miss_ms: 5.0
  realtime_priority: 0         # 0: the unit's CPUSchedulingPolicy=fifo applies; 1-49 outside systemd
  quiet_guard_ms: 1.5          # telemetry/log threads pause this long before a sample is due
  exit_when_done: true
