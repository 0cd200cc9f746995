"""A scripted PX4-like autopilot on loopback for the daemon's failsafe tests.

Not a simulator: the vehicle stands still at ``pos_ned_m``. The autopilot (system 1,
component 1, MAV_AUTOPILOT_PX4) sends HEARTBEAT with a PX4 ``custom_mode`` at ``heartbeat_hz``
and ODOMETRY either at 100 Hz on the wall clock (``lockstep=False``) or lockstep-style (the
next ODOMETRY after the daemon answered the previous one, or after ``lockstep_timeout_s``).
It acknowledges every COMMAND_LONG (ACCEPTED) and acts on DO_SET_MODE, ARM/DISARM and
NAV_LAND like PX4, answers PARAM_REQUEST_READ from ``params`` (REAL32; a name not in it, or
``answer_params = False``, gets no answer), and records every message it receives with its
monotonic arrival time, so a test controls exactly what the "autopilot" does and sees exactly
what the daemon sent.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time

from repc_companion.link._mav import mavlink

from ._daemon import Daemon, wait_until

OFFBOARD = 6 << 16
AUTO_LOITER = 4 << 16 | 3 << 24
AUTO_LAND = 4 << 16 | 6 << 24
POSCTL = 3 << 16

NAN_COV = [math.nan] * 21


def diag_cov(variances) -> list[float]:
    """Upper triangle (21) of a diagonal 6x6 covariance."""
    out, k = [], 0
    for i in range(6):
        for j in range(i, 6):
            out.append(float(variances[i]) if i == j else 0.0)
            k += 1
    return out


GOOD_POSE_COV = diag_cov([1e-4] * 3 + [1e-4] * 3)
GOOD_VEL_COV = diag_cov([4e-4] * 3 + [1e-4] * 3)


class FakePX4:
    def __init__(self, companion_port: int, *, lockstep: bool = False,
                 heartbeat_hz: float = 10.0, odometry_hz: float = 100.0,
                 lockstep_timeout_s: float = 0.05, pos_ned_m=(0.0, 0.0, 0.0)):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.companion = ("127.0.0.1", companion_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.lockstep = lockstep
        self.hb_period = 1.0 / heartbeat_hz
        self.odom_period = 1.0 / odometry_hz
        self.lockstep_timeout_s = lockstep_timeout_s
        self.pos = tuple(float(v) for v in pos_ned_m)
        # What the test controls (plain attributes; read by the thread every iteration).
        self.custom_mode = AUTO_LOITER
        self.armed = False
        self.stream_odometry = True
        self.pose_cov = list(GOOD_POSE_COV)
        self.vel_cov = list(GOOD_VEL_COV)
        self.params = {"COM_OF_LOSS_T": 0.5}
        self.answer_params = True
        self.ignore_commands: set[int] = set()   # MAV_CMDs neither acknowledged nor applied
        # What the test reads.
        self.lock = threading.Lock()
        self.received: list[tuple[float, object]] = []   # (t_rx monotonic, message)
        self.odometry_sent: list[float] = []              # monotonic send times
        self.heartbeats_sent: list[tuple[float, int]] = []  # (t, custom_mode)
        self.t0 = time.monotonic()
        self._awaiting_reply = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-px4", daemon=True)

    # -------------------------------------------------------------- lifecycle
    def start(self) -> FakePX4:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def __enter__(self) -> FakePX4:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # -------------------------------------------------------------- test API
    def set_mode(self, custom_mode: int, timeout_s: float = 2.0) -> float:
        """Change the mode (as a pilot would): the autopilot's thread sends a HEARTBEAT before
        anything else it sends (one sender, so the wire order is the send order); returns the
        time it was sent."""
        done = threading.Event()
        with self.lock:
            self._mode_request = (custom_mode, done)
        if not self._thread.is_alive():
            self._send_requested_mode()
        assert done.wait(timeout_s), "the fake autopilot did not send the mode change"
        return self._mode_sent_t

    def of_type(self, mtype: str, since: float = -math.inf) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, m) for t, m in self.received if m.get_type() == mtype and t >= since]

    def setpoints(self, since: float = -math.inf) -> list[tuple[float, object]]:
        """SET_ATTITUDE_TARGETs that command (attitude + thrust); lockstep ticks excluded."""
        return [(t, m) for t, m in self.of_type("SET_ATTITUDE_TARGET", since)
                if not m.type_mask & 128]

    def commands(self, command: int, since: float = -math.inf) -> list[tuple[float, object]]:
        return [(t, m) for t, m in self.of_type("COMMAND_LONG", since) if m.command == command]

    def wait(self, predicate, timeout_s: float, poll_s: float = 0.005):
        """Poll ``predicate()`` until truthy (returned) or the timeout (None)."""
        return wait_until(predicate, timeout_s, poll_s)

    # -------------------------------------------------------------- wire
    def _send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        try:
            self.sock.sendto(buf, self.companion)
        except OSError:
            pass

    def _send_heartbeat(self) -> float:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        mode = self.custom_mode
        self._send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, mode,
            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY, 3))
        t = time.monotonic()
        with self.lock:
            self.heartbeats_sent.append((t, mode))
        return t

    def _send_odometry(self) -> None:
        t = time.monotonic()
        x, y, z = self.pos
        self._send(mavlink.MAVLink_odometry_message(
            int((t - self.t0) * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED,
            x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            list(self.pose_cov), list(self.vel_cov), 0, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
            100))
        with self.lock:
            self.odometry_sent.append(t)

    _mode_request: tuple[int, threading.Event] | None = None
    _mode_sent_t = math.nan

    def _send_requested_mode(self) -> None:
        with self.lock:
            req, self._mode_request = self._mode_request, None
        if req is not None:
            self.custom_mode = req[0]
            self._mode_sent_t = self._send_heartbeat()
            req[1].set()

    def _on_command(self, m) -> None:
        cmd, result = m.command, mavlink.MAV_RESULT_ACCEPTED
        if cmd in self.ignore_commands:
            return
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            self.custom_mode = int(m.param2) << 16 | int(m.param3) << 24
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1.0
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            self.custom_mode = AUTO_LAND
        self._send(mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, m.get_srcSystem(),
                                                       m.get_srcComponent()))
        if cmd in (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                   mavlink.MAV_CMD_NAV_LAND):
            self._send_heartbeat()

    def _on_param_request(self, m) -> None:
        names = sorted(self.params)
        if not self.answer_params or m.param_id not in self.params:
            return
        self._send(mavlink.MAVLink_param_value_message(
            m.param_id.encode(), float(self.params[m.param_id]), mavlink.MAV_PARAM_TYPE_REAL32,
            len(names), names.index(m.param_id)))

    def _receive(self, timeout_s: float) -> None:
        r, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        while r:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, OSError):
                return
            t = time.monotonic()
            try:
                msgs = self.rx.parse_buffer(data) or []
            except mavlink.MAVError:
                msgs = []
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    continue
                with self.lock:
                    self.received.append((t, m))
                if m.get_type() == "COMMAND_LONG":
                    self._on_command(m)
                elif m.get_type() == "PARAM_REQUEST_READ":
                    self._on_param_request(m)
                elif m.get_type() == "SET_ATTITUDE_TARGET":
                    self._awaiting_reply = False
            r, _, _ = select.select([self.sock], [], [], 0)

    def _run(self) -> None:
        next_hb = next_odom = time.monotonic()
        last_odom = -math.inf
        while not self._stop.is_set():
            self._send_requested_mode()
            now = time.monotonic()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb += self.hb_period
            if self.stream_odometry:
                if self.lockstep:
                    due = not self._awaiting_reply or now - last_odom > self.lockstep_timeout_s
                else:
                    due = now >= next_odom
                if due:
                    self._send_odometry()
                    last_odom = now
                    self._awaiting_reply = True
                    next_odom = max(next_odom + self.odom_period, now - self.odom_period)
            else:
                next_odom = now
            wake = min(next_hb, next_odom if not self.lockstep else now + 0.002)
            self._receive(min(0.002, wake - time.monotonic()))


@contextlib.contextmanager
def airborne(tmp_path, cfg=None, *, lockstep=False, name="daemon", settle_s=0.3):
    """Daemon + fake autopilot, yielded once the daemon has armed the vehicle and streams
    controller setpoints in TAKEOFF. Both are stopped (by PID / thread join) on exit."""
    cfg = dict(cfg or {})
    if lockstep:
        cfg.setdefault("loop", {})["trigger"] = "state"
    d = Daemon(tmp_path, cfg, name=name)
    ap = FakePX4(d.port, lockstep=lockstep).start()
    try:
        d.start()
        armed = ap.wait(lambda: ap.armed and ap.custom_mode == OFFBOARD, 15.0)
        assert armed, f"the daemon did not arm the vehicle in OFFBOARD:\n{d.output()[-2000:]}"
        time.sleep(settle_s)
        assert d.alive(), d.output()[-2000:]
        yield ap, d
    finally:
        d.stop()
        ap.close()
