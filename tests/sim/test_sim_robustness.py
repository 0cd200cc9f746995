"""Random bytes and malformed MAVLink sent to the plant's port are counted, never a crash."""

import math
import socket
import struct
import time

import numpy as np

from ._companion import mavlink


def _frame_v2(msgid: int, payload: bytes, seq: int, crc_extra: int, good_crc: bool) -> bytes:
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 42, 191, msgid & 0xFFFF, msgid >> 16
    )
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    value = crc.crc if good_crc else (crc.crc ^ 0x5A5A)
    return header + payload + struct.pack("<H", value)


def test_garbage_and_malformed_mavlink_do_not_crash(session_factory):
    s = session_factory(timeout_s=0.01)
    s.step(20, thrust=0.0)
    plant_addr = ("127.0.0.1", s.plant.endpoint.conn.port.getsockname()[1])
    rng = np.random.default_rng(1234)
    sat = mavlink.MAVLink_set_attitude_target_message
    good = s.comp.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.1).pack(
        s.comp.mav
    )
    junk = []
    for _ in range(300):  # random bytes
        junk.append(rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8).tobytes())
    for i in range(100):  # v2 frames with bad CRC, random ids and lengths
        payload = rng.integers(0, 256, rng.integers(0, 255)).astype(np.uint8).tobytes()
        junk.append(_frame_v2(int(rng.integers(0, 2**24)), payload, i % 256, 0, good_crc=False))
    for i in range(50):  # unknown message ids with a self-consistent CRC
        junk.append(_frame_v2(42000 + i, b"\x01\x02\x03", i, 7, good_crc=True))
    for cut in range(1, len(good)):  # every truncation of a valid setpoint
        junk.append(good[:cut])
    junk.append(b"\xfe" * 500)  # MAVLink 1 start bytes
    junk.append(good[:20] + b"\xfd\xfd\xfd" + good)  # a valid frame after garbage
    assert sat.id == mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for i, blob in enumerate(junk):
            raw.sendto(blob, plant_addr)
            if i % 50 == 49:
                time.sleep(0.02)  # a flood beyond the socket buffer is just dropped by UDP
    time.sleep(0.2)
    # Well-formed messages with hostile contents
    s.comp.mav.set_attitude_target_send(0, 1, 1, 7, [math.nan, 0, 0, 0], 0, 0, 0, math.inf)
    s.comp.mav.set_attitude_target_send(0, 1, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5)
    assert s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, math.nan) == 2
    assert s.command(mavlink.MAV_CMD_DO_SET_MODE, math.inf, math.nan) == 2
    assert s.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, math.nan, 1000) == 2
    s.step(20, thrust=0.0)
    assert s.thread.is_alive()
    c = s.plant.endpoint.counters
    assert c["rx_bad"] + c["rx_error"] > 100
    assert s.world.autopilot.setpoint.q_wxyz is not None
    assert np.all(np.isfinite(s.world.autopilot.setpoint.q_wxyz))
    assert s.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0  # still serving
