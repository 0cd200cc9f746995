"""A minimal pymavlink companion for the plant tests (loopback only, bounded waits)."""

from __future__ import annotations

import contextlib
import math
import os
import socket
import subprocess
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from repc_sim.frames import quat_from_euler
from repc_sim.plant import plant_command

mavlink = mavutil.mavlink
PX4_OFFBOARD = 6


def free_udp_port() -> int:
    """A currently free UDP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Companion:
    """Listens on udpin:127.0.0.1:port (the plant sends there with udpout)."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=42, source_component=191
        )
        self.mav = self.conn.mav
        self.acks: list = []
        self.last: dict = {}

    def close(self) -> None:
        self.conn.close()

    def recv(self, timeout_s: float = 1.0):
        """Next message (None on timeout); remembers the last of each type and every ACK."""
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if msg is not None:
            self.last[msg.get_type()] = msg
            if msg.get_type() == "COMMAND_ACK":
                self.acks.append(msg)
        return msg

    def wait_for(self, mtype: str, timeout_s: float = 5.0, pred=lambda m: True):
        """First message of type ``mtype`` satisfying ``pred`` within timeout (else None)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.recv(max(end - time.monotonic(), 0.01))
            if msg is not None and msg.get_type() == mtype and pred(msg):
                return msg
        return None

    def command(
        self, cmd: int, *params: float, timeout_s: float = 2.0, send_setpoint=None
    ) -> int | None:
        """COMMAND_LONG to the autopilot; returns the ACK result (None on timeout).
        ``send_setpoint`` is called while waiting (keeps a stream alive)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if send_setpoint is not None:
                send_setpoint()
            msg = self.recv(0.02)
            if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                return msg.result
        return None

    def setpoint(self, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, thrust=0.5, type_mask=7) -> None:
        """SET_ATTITUDE_TARGET with q_wxyz from Euler angles and normalized thrust."""
        q = [float(x) for x in quat_from_euler(roll_rad, pitch_rad, yaw_rad)]
        self.mav.set_attitude_target_send(0, 1, 1, type_mask, q, 0.0, 0.0, 0.0, thrust)


def start_plant(*args: str) -> subprocess.Popen:
    """Start ``python -m repc_sim *args`` (stdout captured)."""
    return subprocess.Popen(
        plant_command(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def stop_plant(proc: subprocess.Popen, timeout_s: float = 10.0) -> tuple[str, str]:
    """SIGTERM the plant by PID, wait, kill if needed; returns (stdout, stderr)."""
    if proc.poll() is None:
        proc.terminate()
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return out, err


@contextlib.contextmanager
def plant_process(*args: str):
    """Context manager: the plant subprocess, always stopped by PID at exit."""
    proc = start_plant(*args)
    try:
        yield proc
    finally:
        stop_plant(proc)


def tilt_deg(q_wxyz) -> float:
    """Tilt angle (deg) of a body->NED quaternion: angle between body z and NED z."""
    _, x, y, _ = q_wxyz
    return math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))
