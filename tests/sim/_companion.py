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
AUTOPILOT_COMPONENT = 1  # the plant's autopilot; its position source is component 197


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


MARKER = {"px4": "ODOMETRY", "ardupilot": "LOCAL_POSITION_NED"}


def _msg_time_s(msg) -> float:
    if hasattr(msg, "time_usec"):
        return msg.time_usec / 1e6
    return msg.time_boot_ms / 1e3


def start_in_process(scenario, port: int, *, flavour: str, seed: int, lockstep: bool,
                     truth_log, timeout_s: float, duration_s: float):
    """(SimPlant, its daemon thread) sending to udpout 127.0.0.1:port; silent."""
    from repc_sim.plant import SimPlant, start_plant_thread

    plant = SimPlant(scenario, flavour=flavour, seed=seed,
                     mavlink_url=f"udpout:127.0.0.1:{port}", lockstep=lockstep,
                     truth_log=truth_log, lockstep_timeout_s=timeout_s, log=lambda s: None)
    return plant, start_plant_thread(plant, duration_s)


def stop_in_process(plant, thread) -> None:
    plant.stop()
    thread.join(10.0)
    assert not thread.is_alive()


class LockstepSession:
    """In-process lockstep plant (daemon thread) + a companion on a free loopback port.

    ``step(n, ...)`` sends one setpoint per step and waits for the next step marker;
    ``idle(n)`` waits for n markers without sending (lost setpoints, advanced on timeout).
    Every received message is kept in ``seen[type]`` (any component: the position source's
    ODOMETRY, component 197, too); the marker and ``count`` are the autopilot's (component 1).
    """

    def __init__(self, scenario, flavour="px4", seed=0, timeout_s=0.5, truth_log=None):
        port = free_udp_port()
        self.comp = Companion(port)
        self.flavour = flavour
        self.marker = MARKER[flavour]
        self.plant, self.thread = start_in_process(scenario, port, flavour=flavour, seed=seed,
                                                   lockstep=True, truth_log=truth_log,
                                                   timeout_s=timeout_s, duration_s=3600.0)
        self.world = self.plant.world
        self.seen: dict[str, list] = {}
        self.t_s = -1.0
        assert self._collect_until("HEARTBEAT", 5.0) is not None

    def close(self) -> None:
        stop_in_process(self.plant, self.thread)
        self.comp.close()

    def _collect_until(self, mtype: str, timeout_s: float, pred=lambda m: True):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.comp.recv(max(end - time.monotonic(), 0.01))
            if msg is None:
                continue
            self.seen.setdefault(msg.get_type(), []).append(msg)
            if msg.get_type() == mtype and pred(msg):
                return msg
        return None

    def _next_marker(self):
        msg = self._collect_until(
            self.marker,
            5.0,
            lambda m: (
                m.get_srcComponent() == AUTOPILOT_COMPONENT and _msg_time_s(m) > self.t_s + 1e-9
            ),
        )
        assert msg is not None, "plant stopped answering"
        self.t_s = _msg_time_s(msg)
        return msg

    def step(self, n: int = 1, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, thrust=0.5, type_mask=7):
        """n lockstep periods with the same setpoint; returns the last marker message."""
        msg = None
        for _ in range(n):
            self.comp.setpoint(roll_rad, pitch_rad, yaw_rad, thrust, type_mask)
            msg = self._next_marker()
        return msg

    def idle(self, n: int):
        """Wait for n markers without sending setpoints."""
        msg = None
        for _ in range(n):
            msg = self._next_marker()
        return msg

    def command(self, cmd: int, *params: float) -> int | None:
        """COMMAND_LONG; returns the ACK result (the plant answers while it waits)."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.comp.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self._collect_until("COMMAND_ACK", 3.0, lambda m: m.command == cmd)
        return None if ack is None else ack.result

    def count(self, mtype: str, component: int | None = AUTOPILOT_COMPONENT) -> int:
        """Messages of ``mtype`` seen from ``component`` (None: from any)."""
        msgs = self.seen.get(mtype, [])
        if component is None:
            return len(msgs)
        return sum(1 for m in msgs if m.get_srcComponent() == component)

    def last(self, mtype: str, component: int = AUTOPILOT_COMPONENT):
        """The newest ``mtype`` seen from ``component`` (the position source, component 197,
        sends a HEARTBEAT of its own), or None."""
        for m in reversed(self.seen.get(mtype, [])):
            if m.get_srcComponent() == component:
                return m
        return None


def fly_lockstep(comp: Companion, duration_s: float, hover_throttle: float) -> int:
    """A deterministic lockstep companion: answers every ODOMETRY of the autopilot (component
    1; not the position source's, component 197) with one setpoint.

    Arms at 0.2 s, enters OFFBOARD at 1.2 s, climbs, then holds 2 m altitude with a PD law on
    the received estimate while rolling/pitching sinusoidally. Returns the number of steps.
    """
    import select

    sock = comp.conn.port
    mav = comp.mav
    armed = offboard = False
    steps = 0
    comp.setpoint(thrust=0.0)
    while True:
        ready, _, _ = select.select([sock], [], [], 2.0)
        if not ready:
            return steps
        data, _ = sock.recvfrom(65535)
        for msg in mav.parse_buffer(data) or []:
            if msg.get_type() != "ODOMETRY" or msg.get_srcComponent() != AUTOPILOT_COMPONENT:
                continue
            t = msg.time_usec / 1e6
            if t >= duration_s - 1e-9:
                return steps
            if t >= 0.2 and not armed:
                mav.command_long_send(
                    1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                )
                armed = True
            if t >= 1.2 and not offboard:
                mav.command_long_send(
                    1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, PX4_OFFBOARD, 0, 0, 0, 0, 0
                )
                offboard = True
            if t < 1.3:
                comp.setpoint(thrust=0.0)
            else:
                thrust = hover_throttle + 0.12 * (msg.z + 2.0) + 0.15 * msg.vz
                roll = 0.15 * math.sin(0.5 * t) - 0.05 * msg.vy
                pitch = 0.10 * math.cos(0.3 * t) + 0.05 * msg.vx
                comp.setpoint(roll, pitch, 0.0, min(max(thrust, 0.0), 1.0))
            steps += 1


# ------------------------------------------------------------------ raw datagrams
VO_COMPONENT = 197  # the plant's position source (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
DT_US = 10_000  # one control period


def scenario_with(name: str, initial=None, **telemetry):
    """A bundled scenario with some ``telemetry`` settings (and ``initial``) replaced."""
    from repc_sim.scenario import load_scenario

    scn = load_scenario(name)
    update = {}
    if telemetry:
        update["telemetry"] = scn.telemetry.model_copy(update=telemetry)
    if initial:
        update["initial"] = scn.initial.model_copy(update=initial)
    return scn.model_copy(update=update) if update else scn


def truth_by_us(path) -> dict:
    """The truth log's records by simulated time in us."""
    from repc_sim.truthlog import read_truth

    return {round(r["t_s"] * 1e6): r for r in read_truth(path)}


class RawPlant:
    """An in-process plant (daemon thread) sending to a raw loopback UDP socket; every datagram
    is kept as the list of its decoded frames, in order. ``lockstep``: ``steps(n)`` answers n
    step markers with one keep-alive setpoint each; the plant stops by itself after
    ``duration_s`` of simulated time."""

    def __init__(
        self, scenario, flavour="px4", lockstep=True, duration_s=1.0, truth_log=None, seed=3
    ):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.flavour = flavour
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.tx = mavlink.MAVLink(None, srcSystem=42, srcComponent=191)
        self.datagrams: list[list] = []
        self.plant_addr = None
        self.plant, self.thread = start_in_process(
            scenario, self.sock.getsockname()[1], flavour=flavour, seed=seed, lockstep=lockstep,
            truth_log=truth_log,
            timeout_s=2.0,  # a loaded machine must not turn a late answer into a loss
            duration_s=duration_s)
        self.n_steps = round(duration_s / 0.01)
        self.t_us = -1

    def close(self) -> None:
        try:
            stop_in_process(self.plant, self.thread)
        finally:
            self.sock.close()

    def recv(self, timeout_s: float = 5.0):
        """The frames of the next datagram (None on timeout)."""
        self.sock.settimeout(timeout_s)
        try:
            data, self.plant_addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return None
        self.rx.buf = bytearray()  # each datagram parsed on its own
        self.rx.buf_index = 0
        self.rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        msgs = self.rx.parse_buffer(data) or []
        assert all(m.get_type() != "BAD_DATA" for m in msgs)
        self.datagrams.append(msgs)
        return msgs

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.tx), self.plant_addr)
        self.tx.seq = (self.tx.seq + 1) % 256

    def _marker(self, msgs):
        for m in msgs:
            if m.get_type() == MARKER[self.flavour] and m.get_srcComponent() == AUTOPILOT_COMPONENT:
                return m
        return None

    @staticmethod
    def _t_us(m) -> int:
        return m.time_usec if hasattr(m, "time_usec") else m.time_boot_ms * 1000

    def next_marker(self, timeout_s: float = 5.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msgs = self.recv(max(end - time.monotonic(), 0.01))
            m = None if msgs is None else self._marker(msgs)
            if m is not None and self._t_us(m) > self.t_us:
                self.t_us = self._t_us(m)
                return m
        raise AssertionError("plant stopped answering")

    def command(self, cmd: int, *params: float) -> int:
        """COMMAND_LONG while time is frozen; the ACK's result."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(self.tx.command_long_encode(1, 1, cmd, 0, *p))
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            for m in self.recv(max(end - time.monotonic(), 0.01)) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                    return m.result
        raise AssertionError("no COMMAND_ACK")

    def steps(self) -> None:
        """Answer every marker with a keep-alive setpoint until the run's last step."""
        if self.t_us < 0:
            self.next_marker()
        while self.t_us < self.n_steps * DT_US:
            self.send(
                self.tx.set_attitude_target_encode(
                    0, 1, 1, 7 | 64 | 128, [1, 0, 0, 0], 0, 0, 0, 0.0
                )
            )
            self.next_marker()
        self.thread.join(10.0)  # the plant ends after its last step
        assert not self.thread.is_alive()

    def takeoff(self) -> None:
        """Arm + AUTO.TAKEOFF (to MIS_TAKEOFF_ALT 2.5 m) at t = 0, then lockstep to the end."""
        self.next_marker()
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF) == 0
        self.steps()

    def source(self, mtype: str | None = None) -> list:
        """Every frame of the position source (component 197; of type ``mtype``), in order."""
        return [
            m
            for msgs in self.datagrams
            for m in msgs
            if m.get_srcComponent() == VO_COMPONENT and mtype in (None, m.get_type())
        ]

    def vo(self) -> list:
        """Every position-source ODOMETRY received, in order."""
        return self.source("ODOMETRY")

    def vo_by_time(self) -> dict:
        """One position-source ODOMETRY per time_usec (the t = 0 one may be repeated while a
        lockstep plant is frozen)."""
        return {m.time_usec: m for m in self.vo()}
