"""MAVLink endpoint of the plant (system 1, component 1, MAVLink 2 over pymavlink): telemetry
streams scheduled on simulated time, incoming messages dispatched to the autopilot logic.
Unknown or malformed input is counted (``counters``) and ignored, never raised.

It also carries the position source (component 197, as a VIO / motion-capture bridge on the
vehicle's network): its own MAVLink sender (own sequence numbers, the autopilot sender's
signing state), one report per new measurement throttled to ``telemetry.vo_odometry_rate_hz``
(its ODOMETRY, or with ``telemetry.vo_message: vision`` VISION_POSITION_ESTIMATE then
VISION_SPEED_ESTIMATE), and while that stream is on a 1 Hz HEARTBEAT of its own, in the step's
datagram before the step marker.
"""

from __future__ import annotations

import math
import select
from collections import Counter

from repc_sim import telemetry as tm
from repc_sim.autopilot import ACCEPTED, DENIED, FORCE_MAGIC, UNSUPPORTED
from repc_sim.mav import mavlink, mavutil
from repc_sim.params import decode_param_value, encode_param_value
from repc_sim.world import World

MSG = {
    "HEARTBEAT": 0,
    "SYS_STATUS": 1,
    "ATTITUDE_QUATERNION": 31,
    "LOCAL_POSITION_NED": 32,
    "LOCAL_POSITION_NED_COV": 64,
    "AUTOPILOT_VERSION": 148,
    "EKF_STATUS_REPORT": 193,
    "EXTENDED_SYS_STATE": 245,
    "ODOMETRY": 331,
}
BUILDERS = {
    0: tm.heartbeat,
    1: tm.sys_status,
    31: tm.attitude_quaternion,
    32: tm.local_position_ned,
    64: tm.local_position_ned_cov,
    148: tm.autopilot_version,
    193: tm.ekf_status_report,
    245: tm.extended_sys_state,
}


def resolve_vo_message(vo_message: str, flavour: str) -> str:
    """``telemetry.vo_message`` with ``auto`` resolved: what the flavour's VIO setups send
    (PX4 bridges ODOMETRY, ArduPilot GUIDED_NOGPS bridges VISION_POSITION_ESTIMATE + SPEED)."""
    if vo_message != "auto":
        return vo_message
    return "vision" if flavour == "ardupilot" else "odometry"


def default_rates_hz(world: World) -> dict[int, float]:
    """Default stream rates (Hz) of the flavour (0 = off)."""
    t = world.scenario.telemetry
    rates = {0: 1.0, 1: 1.0, 31: t.attitude_quaternion_rate_hz, 32: t.local_position_ned_rate_hz}
    if world.flavour.name == "px4":
        rates.update({245: 1.0, 331: t.odometry_rate_hz, 64: t.local_position_ned_cov_rate_hz})
    else:
        rates.update({193: t.ekf_status_report_rate_hz})
    return rates


class MavlinkEndpoint:
    """See module docstring. ``url`` is a pymavlink connection string (udpin:/udpout:)."""

    def __init__(self, url: str, world: World, lockstep: bool = False):
        self.url = url
        self.lockstep = lockstep
        self.step_marker = 331 if world.flavour.name == "px4" else 32
        self.world = world
        self.conn = mavutil.mavlink_connection(url, source_system=1, source_component=1)
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        self.counters: Counter[str] = Counter()
        self._defaults = default_rates_hz(world)
        self.rates_hz = dict(self._defaults)
        self.setpoints = 0  # SET_ATTITUDE_TARGET received since last reset_setpoints()
        self.diag_only = world.scenario.telemetry.odometry_cov_diagonal_only
        # The position source: another component of the same system, its own sequence numbers;
        # the signing state object is shared, so it signs exactly when and as the autopilot does
        # (one key, one monotonic timestamp).
        self.vo_mav = mavlink.MAVLink(
            None, srcSystem=self.mav.srcSystem, srcComponent=tm.VO_COMPONENT_ID
        )
        self.vo_mav.signing = self.mav.signing
        telemetry = world.scenario.telemetry
        vo_hz = telemetry.vo_odometry_rate_hz
        # whole control periods between two sent measurements (0 = off), rounded as the rates
        self.vo_every = max(1, round(1.0 / (vo_hz * world.dt_s))) if vo_hz > 0 else 0
        self._vo_report = tm.VO_REPORTS[resolve_vo_message(telemetry.vo_message,
                                                           world.flavour.name)]
        self._vo_meas_step = -1  # step of the newest measurement looked at
        self._vo_sent_step = -(10**9)  # step of the newest measurement sent
        self._vo_msgs: tuple = ()  # its messages (encoded once; packed again only while frozen)
        # the source's own 1 Hz HEARTBEAT (while its stream is on), on simulated time as ours
        self.vo_hb_every = max(1, round(1.0 / world.dt_s))
        self._vo_hb = tm.vo_heartbeat(self.vo_mav)

    # --------------------------------------------------------------------- output
    def _send(self, msg) -> None:
        try:
            self.conn.mav.send(msg)
            self.counters["tx"] += 1
        except OSError:
            self.counters["tx_error"] += 1  # e.g. nobody listening yet on udpin

    def _build(self, msg_id: int):
        if msg_id == 331:
            return tm.odometry(self.mav, self.world, self.diag_only)
        return BUILDERS[msg_id](self.mav, self.world)

    def _vo_due(self) -> list:
        """The position source's messages due now, in wire order (empty when none): its
        HEARTBEAT every ``vo_hb_every`` steps, then the report of a new measurement at least
        ``vo_every`` steps after the last one sent; while time is frozen at t = 0 (lockstep,
        before the first setpoint) both again, with the state they are re-sent with."""
        if not self.vo_every:
            return []
        w = self.world
        due = [self._vo_hb] if w.step_index % self.vo_hb_every == 0 else []
        step = w.last_meas_step
        if step != self._vo_meas_step:
            self._vo_meas_step = step
            if step - self._vo_sent_step >= self.vo_every:
                self._vo_sent_step = step
                self._vo_msgs = self._vo_report(self.vo_mav, w)
                due += self._vo_msgs
        elif w.step_index == 0:
            due += self._vo_msgs
        return due

    def _pack_vo(self, msgs) -> list[bytes]:
        # packed where they go in the datagram: signing timestamps stay in wire order
        vo = self.vo_mav
        frames = []
        for msg in msgs:
            frames.append(msg.pack(vo))
            vo.seq = (vo.seq + 1) % 256
        return frames

    def send_streams(self) -> None:
        """Send every stream due at the world's current step (rates are whole-step divisors),
        packed into ONE UDP datagram as PX4 does, the step marker (ODOMETRY for PX4,
        LOCAL_POSITION_NED for ArduPilot) last and the position source's messages (component
        197) just before it; in lockstep the marker goes out every step."""
        k = self.world.step_index
        mav = self.mav
        chunks = []
        marker = self.step_marker
        vo = self._vo_due()
        for msg_id in sorted(self.rates_hz, key=lambda m: (m == marker, m)):
            hz = self.rates_hz[msg_id]
            if hz <= 0:
                continue
            every = (
                1
                if (self.lockstep and msg_id == marker)
                else max(1, round(1.0 / (hz * self.world.dt_s)))
            )
            if k % every == 0:
                if msg_id == marker and vo:
                    chunks += self._pack_vo(vo)
                    vo = []
                chunks.append(self._build(msg_id).pack(mav))
                mav.seq = (mav.seq + 1) % 256
        if vo:  # no marker in this datagram
            chunks += self._pack_vo(vo)
        if not chunks:
            return
        try:
            self.conn.write(b"".join(chunks))
            self.counters["tx"] += len(chunks)
        except OSError:
            self.counters["tx_error"] += 1

    def send_statustext(self, text: str) -> None:
        self._send(self.mav.statustext_encode(mavlink.MAV_SEVERITY_INFO, text[:50].encode()))

    # --------------------------------------------------------------------- input
    def wait(self, timeout_s: float) -> bool:
        """Block until input is readable or timeout; True if readable."""
        try:
            r, _, _ = select.select([self.conn.port.fileno()], [], [], max(timeout_s, 0.0))
        except (OSError, ValueError):
            return False
        return bool(r)

    def poll(self) -> int:
        """Handle every pending message; returns the number of setpoints among them."""
        before = self.setpoints
        if isinstance(self.conn, mavutil.mavudp):
            self._poll_datagrams()
        else:
            self._poll_stream()
        return self.setpoints - before

    def _poll_datagrams(self) -> None:
        # One datagram = whole frames: parse it alone and drop any partial frame it ends with,
        # so garbage can never swallow the next datagram's messages.
        mav = self.mav
        for _ in range(10000):
            try:
                data = self.conn.recv()
            except OSError:
                self.counters["rx_error"] += 1
                break
            if not data:
                break
            try:
                msgs = mav.parse_buffer(data) or []
            except Exception:  # malformed bytes must never stop the plant
                self.counters["rx_error"] += 1
                msgs = []
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
            for msg in msgs:
                try:
                    self._dispatch(msg)
                except Exception:
                    self.counters["rx_error"] += 1

    def _poll_stream(self) -> None:
        for _ in range(10000):
            try:
                msg = self.conn.recv_msg()
            except Exception:  # malformed bytes must never stop the plant
                self.counters["rx_error"] += 1
                continue
            if msg is None:
                break
            try:
                self._dispatch(msg)
            except Exception:
                self.counters["rx_error"] += 1

    def _dispatch(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters["rx_bad"] += 1
            return
        self.counters["rx"] += 1
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is None:
            self.counters["rx_ignored"] += 1
            return
        handler(msg)

    @staticmethod
    def _for_us(msg) -> bool:
        """Addressed to the autopilot (system 1, component 1) or broadcast (0), as PX4 and
        ArduPilot take them."""
        return (getattr(msg, "target_system", 1) in (0, 1)
                and getattr(msg, "target_component", 1) in (0, 1))

    def _on_heartbeat(self, msg) -> None:
        self.counters["rx_heartbeat"] += 1

    def _on_timesync(self, msg) -> None:
        """Answer a TIMESYNC request (tc1 == 0) with our simulated time in ns."""
        if msg.tc1 == 0:
            now_ns = round(self.world.t_s * 1e9)
            self._send(self.mav.timesync_encode(now_ns, msg.ts1))

    def _on_set_attitude_target(self, msg) -> None:
        if not self._for_us(msg):
            return
        w = self.world
        w.autopilot.on_setpoint(
            w.t_s,
            msg.type_mask,
            msg.q,
            (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
            msg.thrust,
        )
        self.setpoints += 1

    def _ack(self, msg, command: int, result: int) -> None:
        self._send(
            self.mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command_long(self, msg) -> None:
        if not self._for_us(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._ack(msg, msg.command, self._command(msg.command, p))

    def _on_command_int(self, msg) -> None:
        if not self._for_us(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._ack(msg, msg.command, self._command(msg.command, p))

    def _command(self, cmd: int, p: tuple) -> int:
        p = tuple(float(x) if math.isfinite(x) else math.nan for x in p)
        w = self.world
        ap = w.autopilot
        t = w.t_s
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return DENIED
            sigma = math.sqrt(max(float(w.estimator.cov_pv[i, i]) for i in range(3)))
            force = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
            return ap.arm(t, p[0] == 1.0, force, sigma)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return DENIED
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return DENIED
            sub = int(p[2]) if w.flavour.name == "px4" and math.isfinite(p[2]) else None
            return ap.request_mode(t, int(p[1]), sub)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(t)
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return ap.land(t)
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1]) if math.isfinite(p[0]) else DENIED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request(int(p[0])) if math.isfinite(p[0]) else DENIED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request(MSG["AUTOPILOT_VERSION"])
        self.counters["rx_unsupported_command"] += 1
        return UNSUPPORTED

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if (msg_id not in BUILDERS and msg_id != 331) or msg_id == 148:
            return UNSUPPORTED
        if msg_id == 331 and self.world.flavour.name != "px4":
            return UNSUPPORTED
        if interval_us == -1:
            self.rates_hz[msg_id] = 0.0
        elif interval_us == 0:
            self.rates_hz[msg_id] = self._defaults.get(msg_id, 0.0)
        elif interval_us > 0 and math.isfinite(interval_us):
            self.rates_hz[msg_id] = min(1e6 / interval_us, 1.0 / self.world.dt_s)
        else:
            return DENIED
        return ACCEPTED

    def _request(self, msg_id: int) -> int:
        if msg_id not in BUILDERS and msg_id != 331:
            return UNSUPPORTED
        self._send(self._build(msg_id))
        return ACCEPTED

    def _on_set_mode(self, msg) -> None:
        if msg.target_system not in (0, 1):
            return
        cm = msg.custom_mode
        if self.world.flavour.name == "px4":
            self.world.autopilot.request_mode(self.world.t_s, (cm >> 16) & 0xFF, (cm >> 24) & 0xFF)
        else:
            self.world.autopilot.request_mode(self.world.t_s, cm, None)

    def _param_value(self, name: str) -> None:
        params = self.world.autopilot.params
        names = sorted(params)
        value, ptype = encode_param_value(self.world.flavour.name, name, params[name])
        self._send(
            self.mav.param_value_encode(name.encode(), value, ptype, len(names), names.index(name))
        )

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode(errors="replace")
        return raw.rstrip("\x00")

    def _on_param_set(self, msg) -> None:
        if not self._for_us(msg):
            return
        name = self._param_name(msg.param_id)
        params = self.world.autopilot.params
        if name not in params or not math.isfinite(msg.param_value):
            self.counters["rx_unknown_param"] += 1
            return
        params[name] = decode_param_value(
            self.world.flavour.name, name, msg.param_value, msg.param_type
        )
        self._param_value(name)

    def _on_param_request_read(self, msg) -> None:
        if not self._for_us(msg):
            return
        params = self.world.autopilot.params
        names = sorted(params)
        name = self._param_name(msg.param_id)
        if not name and 0 <= msg.param_index < len(names):
            name = names[msg.param_index]
        if name in params:
            self._param_value(name)

    def _on_param_request_list(self, msg) -> None:
        if not self._for_us(msg):
            return
        for name in sorted(self.world.autopilot.params):
            self._param_value(name)

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass
