"""A small in-test MAVLink autopilot on loopback (thread + UDP socket + pymavlink parser).

Not a simulator: it answers heartbeats/commands and sends what a test tells it to send, and
records everything it receives.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time

from repc_companion.link import codec
from repc_companion.link._mav import mavlink


class FakeAutopilot:
    def __init__(self, sysid=1, compid=1, autopilot=mavlink.MAV_AUTOPILOT_PX4,
                 custom_mode=3 << 16, signing_key=None, bind_port=0, heartbeat_hz=20.0,
                 ack_results=None, ack_in_progress_first=(), ignore_first=None,
                 params=None, param_ignore_first=0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.address = self.sock.getsockname()
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None)
        if signing_key is not None:
            for m in (self.mav, self.rx):
                m.signing.secret_key = signing_key
                m.signing.sign_outgoing = True
                m.signing.link_id = 1
                m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.autopilot = autopilot
        self.custom_mode = custom_mode
        self.heartbeat_hz = heartbeat_hz
        self.ack_results = dict(ack_results or {})
        self.ack_in_progress_first = set(ack_in_progress_first)
        self.ignore_first = dict(ignore_first or {})  # command -> how many to ignore
        # PARAM_REQUEST_READ answers: name -> (value, MAV_PARAM_TYPE, flavour encoding)
        self.params = dict(params or {})
        self.param_ignore_first = param_ignore_first  # requests left unanswered first
        self.companion: tuple[str, int] | None = None
        self.received: list = []
        self.lock = threading.Lock()
        self.cond = threading.Condition(self.lock)
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="fake-autopilot", daemon=True)

    def start(self, companion_addr=None):
        self.companion = companion_addr
        self._thread.start()
        return self

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def send(self, msg):
        with self._send_lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            self.send_raw(buf)

    def send_raw(self, buf: bytes):
        if self.companion is not None:
            self.sock.sendto(buf, self.companion)

    def of_type(self, mtype):
        with self.lock:
            return [m for m in self.received if m.get_type() == mtype]

    def wait_for(self, mtype, count=1, timeout_s=2.0):
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                got = [m for m in self.received if m.get_type() == mtype]
                if len(got) >= count:
                    return got
                left = deadline - time.monotonic()
                if left <= 0:
                    return got
                self.cond.wait(left)

    def heartbeat(self):
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, self.autopilot,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, self.custom_mode,
            mavlink.MAV_STATE_STANDBY, 3)

    def _run(self):
        next_hb = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat_hz > 0 and now >= next_hb and self.companion is not None:
                self.send(self.heartbeat())
                next_hb = now + 1.0 / self.heartbeat_hz
            r, _, _ = select.select([self.sock], [], [], 0.005)
            if not r:
                continue
            try:
                data, addr = self.sock.recvfrom(65535)
            except OSError:
                continue
            if self.companion is None:
                self.companion = addr
            with contextlib.suppress(Exception):
                msgs = self.rx.parse_buffer(data) or []
                for m in msgs:
                    self._on_msg(m)

    def _on_msg(self, m):
        with self.cond:
            self.received.append(m)
            self.cond.notify_all()
        if m.get_type() == "PARAM_REQUEST_READ" and m.param_id in self.params:
            if self.param_ignore_first > 0:
                self.param_ignore_first -= 1
                return
            value, ptype, flavour = self.params[m.param_id]
            self.send(codec.encode_param_value(m.param_id, value, ptype, flavour,
                                               len(self.params), 0))
        if m.get_type() == "COMMAND_LONG":
            cmd = m.command
            if self.ignore_first.get(cmd, 0) > 0:
                self.ignore_first[cmd] -= 1
                return
            if cmd in self.ack_in_progress_first:
                self.ack_in_progress_first.discard(cmd)
                self.send(mavlink.MAVLink_command_ack_message(
                    cmd, mavlink.MAV_RESULT_IN_PROGRESS, 50, 0, m.get_srcSystem(),
                    m.get_srcComponent()))
            result = self.ack_results.get(cmd, mavlink.MAV_RESULT_ACCEPTED)
            if cmd == mavlink.MAV_CMD_DO_SET_MODE and result == mavlink.MAV_RESULT_ACCEPTED:
                if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                    self.custom_mode = (int(m.param2) << 16) | (int(m.param3) << 24)
                else:
                    self.custom_mode = int(m.param2)
            self.send(mavlink.MAVLink_command_ack_message(
                cmd, result, 100, 0, m.get_srcSystem(), m.get_srcComponent()))
