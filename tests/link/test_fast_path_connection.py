"""MavlinkConnection's UDP fast path against its pymavlink reader, on 127.0.0.1 (bounded): the
same datagrams give the same counters, slots and pymavlink statistics; a setpoint goes back to
the udpin peer byte-identical to pymavlink's packing (signed too)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import select
import socket
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from repc_companion.link import codec, connection, frames, odometry_native
from repc_companion.link._mav import mavlink
from repc_companion.link.connection import MavlinkConnection

from .test_frames import assert_same

NAN = math.nan
KEY = bytes(range(32))


def run(coro, timeout_s=20.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


class Peer:
    """The autopilot side: a plain UDP socket and a pymavlink packer."""

    def __init__(self, sysid=1, compid=1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.address = self.sock.getsockname()
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, msg, skip=0, **kw) -> bytes:
        self.mav.seq = (self.mav.seq + skip) % 256
        buf = msg.pack(self.mav, **kw)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def close(self):
        self.sock.close()


def deliver(conn: MavlinkConnection, peer: Peer, data: bytes) -> None:
    """Send one datagram and run the connection's reader once it is readable."""
    peer.sock.sendto(data, conn.local_address)
    r, _, _ = select.select([conn._file.port], [], [], 2.0)
    assert r, "datagram not delivered"
    conn.read_now()


@contextlib.asynccontextmanager
async def pair(**kw):
    """A fast-path and a pymavlink-reader connection (udpin), both without heartbeats."""
    conns = [MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0,
                               udp_fast_path=fast, **kw) for fast in (True, False)]
    try:
        for c in conns:
            await c.open()
        yield conns
    finally:
        for c in conns:
            await c.close()


def odometry(i=0, frame=mavlink.MAV_FRAME_LOCAL_NED, child=mavlink.MAV_FRAME_BODY_FRD,
             cov="diag"):
    iu = np.triu_indices(6)
    if cov == "diag":
        c = np.full((6, 6), NAN)
        np.fill_diagonal(c, 0.01 * (1 + i % 3))
    else:
        a = np.arange(36.0).reshape(6, 6) / 50 + np.eye(6) * (i % 5)
        c = a @ a.T
    tri = c[iu].tolist()
    return mavlink.MAVLink_odometry_message(
        1000 + i, frame, child, i * 0.01, 0.5, -1, [1, 0, 0.1 * (i % 4), 0], 0.5, 0.1, 0,
        0, 0, 0.2, tri, tri, i % 7, mavlink.MAV_ESTIMATOR_TYPE_VIO, 90 - i)


def heartbeat():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                             mavlink.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4, 3)


def datagrams(peer: Peer, vo: Peer) -> list[bytes]:
    """Mixed datagrams: state, other messages, errors of every kind (no truncated tails:
    pymavlink's reader would glue those to the next datagram)."""
    att = mavlink.MAVLink_attitude_quaternion_message(5, 1, 0, 0, 0.1, 0.01, 0.02, 0.03,
                                                      [0] * 4)
    lpn = mavlink.MAVLink_local_position_ned_message(5, 1, 2, 3, 0.1, 0.2, 0.3)
    flu = odometry(3, frame=mavlink.MAV_FRAME_LOCAL_FLU)
    bad_crc = bytearray(peer.pack(lpn))
    bad_crc[-1] ^= 0xFF
    flags = bytearray(peer.pack(att))
    flags[2] = 0x04
    unknown = frames.frame_v2(59999, b"\x00", b"\x07\x08", 17, 1, 1)
    signed_tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signed_tx.signing.secret_key, signed_tx.signing.sign_outgoing = KEY, True
    signed_tx.signing.link_id, signed_tx.signing.timestamp = 2, 10**11
    signed_tx.seq = 200
    bad_odo = bytearray(peer.pack(odometry(11)))
    bad_odo[20] ^= 0x01
    out = [
        peer.pack(heartbeat()),
        peer.pack(att) + peer.pack(mavlink.MAVLink_system_time_message(1, 2)) + peer.pack(lpn)
        + peer.pack(odometry(1)),
        peer.pack(att) + bytes(bad_crc) + peer.pack(odometry(2, cov="full")),
        b"\x00\x01garbage" + peer.pack(lpn) + b"\x10\x11" + peer.pack(odometry(4)) + b"\x99",
        peer.pack(heartbeat(), force_mavlink1=True) + peer.pack(lpn, force_mavlink1=True),
        peer.pack(flu) + peer.pack(odometry(5, child=mavlink.MAV_FRAME_LOCAL_NED)),
        unknown + bytes(flags) + peer.pack(lpn, skip=3),  # a gap of 3 in the sequence
        lpn.pack(signed_tx) + peer.pack(mavlink.MAVLink_command_ack_message(176, 0, 0, 0, 1, 191)),
        vo.pack(odometry(6, cov="full")) + vo.pack(lpn) + peer.pack(odometry(7)),
        peer.pack(mavlink.MAVLink_ekf_status_report_message(0x1F, 0.1, 0.2, 0.3, 0, 0, 0))
        + peer.pack(mavlink.MAVLink_local_position_ned_cov_message(
            9, 2, *range(9), np.eye(9)[np.triu_indices(9)].tolist())),
        # a state sample alone in its datagram (the compiled datagram path when built) ...
        peer.pack(odometry(8)),
        vo.pack(odometry(9)),                       # ... of another component
        vo.pack(odometry(10, cov="full")),          # ... that needs the PSD test (Python)
        bytes(bad_odo),                             # ... with a bad CRC
        peer.pack(odometry(12, frame=mavlink.MAV_FRAME_LOCAL_FLU)),  # ... unsupported frame
        peer.pack(odometry(13)),
    ]
    return out


def _pymavlink_stats(conn):
    f = conn._file
    m = f.mav
    return (dict(f.last_seq), f.mav_loss, f.mav_count, m.total_packets_received,
            m.total_bytes_received, m.total_receive_errors, set(f.clients))


@pytest.fixture(params=["auto", "python"])
def link_kernels(request):
    """The compiled framing, ODOMETRY builder and packer (when built), then the Python ones."""
    odometry_native.select(request.param)
    yield request.param
    odometry_native.select()


def test_fast_path_equals_pymavlink_reader_on_mixed_datagrams(link_kernels):
    async def main():
        async with pair() as (fast, slow):
            assert fast._datagram_port is not None and slow._datagram_port is None
            peers = {}
            for conn in (fast, slow):
                peer, vo = Peer(), Peer(compid=197)
                peers[conn] = (peer, vo)
                for data in datagrams(peer, vo):
                    deliver(conn, peer, data)
            assert fast.counters.as_dict() == slow.counters.as_dict()
            c = fast.counters
            # 2 bad CRCs, 3 runs of garbage, incompat flags; 2 LOCAL_FLU; SYSTEM_TIME, UNKNOWN
            assert c.dropped_malformed == 6 and c.decode_errors == 2 and c.ignored == 2
            assert c.received == c.decoded + c.ignored + c.dropped_malformed + c.decode_errors
            assert fast._slots_by_src.keys() == slow._slots_by_src.keys()
            for key, slot in fast._slots_by_src.items():
                ref = slow._slots_by_src[key]
                assert slot.count == ref.count, key
                assert_same(slot.value, ref.value)
            assert fast._slots.keys() == slow._slots.keys()
            for cls, slot in fast._slots.items():
                assert_same(slot.value, slow._slots[cls].value)
                assert slot.count == slow._slots[cls].count
            sf, ss = _pymavlink_stats(fast), _pymavlink_stats(slow)
            assert sf[:6] == ss[:6]
            assert sf[1] >= 3  # the sequence gap is counted as loss
            assert sf[6] == {peers[fast][0].address}  # every datagram came from the peer
            assert ss[6] == {peers[slow][0].address}
            assert fast.autopilot is not None and fast.target_system == 1
            for peer, vo in peers.values():
                peer.close()
                vo.close()
    run(main())


@pytest.mark.skipif(frames.scan() is None, reason="compiled builder not built")
def test_a_state_sample_alone_in_its_datagram_is_built_by_the_compiled_scan(monkeypatch):
    """``frames.scan`` frames the datagram and builds the sample (framing and CRC in C); what
    it declines goes the generic way. The mixed datagrams give the same result as
    pymavlink's reader."""
    built = []
    real = frames.scan()

    def spy(data, build_odometry):
        chunks = real(data, build_odometry)
        built.append(len(chunks) == 1 and chunks[0][3] == frames.DECODED)
        return chunks

    async def main():
        async with pair() as (fast, slow):
            peer, vo = Peer(), Peer(compid=197)
            monkeypatch.setattr(frames, "scan", lambda: spy)
            for data in datagrams(peer, vo):
                deliver(fast, peer, data)
            monkeypatch.undo()
            peer2, vo2 = Peer(), Peer(compid=197)
            for data in datagrams(peer2, vo2):
                deliver(slow, peer2, data)
            assert fast.counters.as_dict() == slow.counters.as_dict()
            assert _pymavlink_stats(fast)[:6] == _pymavlink_stats(slow)[:6]
            for key, slot in fast._slots_by_src.items():
                assert slot.count == slow._slots_by_src[key].count, key
                assert_same(slot.value, slow._slots_by_src[key].value)
            for p in (peer, vo, peer2, vo2):
                p.close()
    run(main())
    # every datagram was offered; the three clean single samples were built in C
    peer, vo = Peer(), Peer(compid=197)
    assert len(built) == len(datagrams(peer, vo))
    peer.close()
    vo.close()
    assert sum(built) == 3


def test_deferred_decoding_gives_the_same_counters_slots_and_statistics(link_kernels):
    """set_eager({Odometry}): the other hot messages are built after the read-done callbacks,
    with the same end result as decoding everything at once (a broken one included)."""
    async def main():
        async with pair() as (lazy, eager):
            lazy.set_eager((codec.Odometry,))
            assert lazy._defer_ids == frames.HOT_MESSAGE_IDS - {331, 0}
            for conn in (lazy, eager):
                peer, vo = Peer(), Peer(compid=197)
                for data in datagrams(peer, vo):
                    deliver(conn, peer, data)
                peer.close()
                vo.close()
            assert not lazy._deferred
            assert lazy.counters.as_dict() == eager.counters.as_dict()
            assert lazy.counters.decoded > 10
            assert lazy._slots_by_src.keys() == eager._slots_by_src.keys()
            for key, slot in lazy._slots_by_src.items():
                assert slot.count == eager._slots_by_src[key].count, key
                assert_same(slot.value, eager._slots_by_src[key].value)
            assert _pymavlink_stats(lazy)[:6] == _pymavlink_stats(eager)[:6]
    run(main())


def test_read_done_callbacks_see_the_eager_messages_before_the_deferred_ones():
    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0)
        peer = Peer()
        seen = []
        try:
            await conn.open()
            conn.set_eager((codec.Odometry,))
            conn.subscribe(codec.AttitudeQuaternion, lambda v, t: seen.append("att"))
            conn.subscribe(codec.CommandAck, lambda v, t: seen.append("ack"))
            conn.subscribe_read_done(lambda: seen.append(
                ("done", conn.latest(codec.Odometry) is not None,
                 conn.latest(codec.Heartbeat) is not None,
                 conn.latest(codec.AttitudeQuaternion) is not None)))
            att = mavlink.MAVLink_attitude_quaternion_message(5, 1, 0, 0, 0, 0, 0, 0, [0] * 4)
            # COMMAND_ACK is pymavlink's to parse (not a hot message)
            ack = mavlink.MAVLink_command_ack_message(176, 0, 0, 0, 1, 191)
            deliver(conn, peer, peer.pack(att) + peer.pack(heartbeat()) + peer.pack(ack)
                    + peer.pack(odometry(1)))
            # the state sample and the heartbeat before the callback; the attitude and the
            # frame for pymavlink after it, in arrival order
            assert seen == [("done", True, True, False), "att", "ack"]
            t = {conn.latest(cls).t_rx_s for cls in (codec.AttitudeQuaternion, codec.Odometry,
                                                     codec.CommandAck)}
            assert len(t) == 1                 # still the wake-up's time
            assert not conn._deferred
            conn.set_eager(None)
            seen.clear()
            deliver(conn, peer, peer.pack(att) + peer.pack(ack) + peer.pack(odometry(2)))
            assert seen == ["att", "ack", ("done", True, True, True)]
        finally:
            peer.close()
            await conn.close()
    run(main())


def test_one_wake_up_reads_every_queued_datagram_and_stops_when_empty():
    """FIONREAD decides whether to read on: a burst of datagrams is read in one wake-up, a
    zero-length datagram is left for the next one, and nothing raises."""
    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0)
        peer = Peer()
        try:
            await conn.open()
            assert conn._reader_fd is not None
            for i in range(3):
                peer.sock.sendto(peer.pack(odometry(i)), conn.local_address)
            peer.sock.sendto(b"", conn.local_address)
            peer.sock.sendto(peer.pack(odometry(9)), conn.local_address)
            deadline = time.monotonic() + 2.0
            while conn._datagram_waiting(conn._datagram_port) is False and \
                    time.monotonic() < deadline:
                time.sleep(0.001)
            time.sleep(0.05)                    # all five are in the socket
            conn.read_now()
            assert conn.latest(codec.Odometry).count == 3      # up to the empty datagram
            assert not conn._datagram_waiting(conn._datagram_port)
            conn.read_now()                     # the empty one, then the last
            conn.read_now()
            assert conn.latest(codec.Odometry).count == 4
            assert conn.latest(codec.Odometry).value.time_usec == 1009
            assert conn.counters.recv_errors == 0
        finally:
            peer.close()
            await conn.close()
    run(main())


def test_every_message_of_a_datagram_gets_the_wake_up_time():
    ticks = iter(range(1, 10**6))

    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0,
                                 clock=lambda: float(next(ticks)))
        peer = Peer()
        try:
            await conn.open()
            att = mavlink.MAVLink_attitude_quaternion_message(5, 1, 0, 0, 0, 0, 0, 0, [0] * 4)
            lpn = mavlink.MAVLink_local_position_ned_message(5, 1, 2, 3, 0.1, 0.2, 0.3)
            deliver(conn, peer, peer.pack(heartbeat()) + peer.pack(att) + peer.pack(lpn)
                    + peer.pack(odometry(1)))
            times = {conn.latest(cls).t_rx_s for cls in (
                codec.Heartbeat, codec.AttitudeQuaternion, codec.LocalPositionNed,
                codec.Odometry)}
            assert len(times) == 1
        finally:
            peer.close()
            await conn.close()
    run(main())


def test_truncated_tail_is_dropped_and_the_next_datagram_is_intact():
    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0)
        peer = Peer()
        try:
            await conn.open()
            whole = peer.pack(odometry(1))
            deliver(conn, peer, peer.pack(heartbeat()) + whole[:40])
            deliver(conn, peer, peer.pack(odometry(2)))
            c = conn.counters
            assert c.dropped_malformed == 1 and c.decoded == 2
            assert conn.latest(codec.Odometry).value.time_usec == 1002
        finally:
            peer.close()
            await conn.close()
    run(main())


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=4),
       st.booleans())
def test_arbitrary_datagrams_are_counted_never_raised(blobs, with_frame):
    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0)
        peer = Peer()
        try:
            await conn.open()
            for blob in blobs:
                data = blob + (peer.pack(odometry(1)) if with_frame else b"")
                deliver(conn, peer, data)
            c = conn.counters
            assert c.recv_errors == 0
            assert c.received == c.decoded + c.ignored + c.dropped_malformed + c.decode_errors
            assert c.received >= len(blobs)
        finally:
            peer.close()
            await conn.close()
    run(main())


def _reference_frame(conn, sent):
    """pymavlink's packing of the setpoint the peer received, with its seq and time."""
    tx = mavlink.MAVLink(None, srcSystem=conn.source_system, srcComponent=conn.source_component)
    tx.seq = sent.get_seq()
    return codec.encode_set_attitude_target(
        sent.q, sent.thrust, sent.target_system, sent.target_component, sent.type_mask,
        sent.time_boot_ms).pack(tx)


def test_udpin_peer_learned_and_setpoint_sent_back_byte_identical(link_kernels):
    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0)
        peer = Peer()
        rx = mavlink.MAVLink(None)
        try:
            await conn.open()
            assert conn.send_attitude_target([1, 0, 0, 0], 0.5) is False  # no autopilot yet
            deliver(conn, peer, peer.pack(heartbeat()) + peer.pack(odometry(1)))
            assert conn.target_system == 1 and peer.address in conn._file.clients
            q = np.array([0.9, 0.1, -0.2, 0.3])
            nbytes = 0
            for i, (thrust, mask) in enumerate([(0.5, 7), (1.7, 7 | 64 | 128), (0.0, 0)]):
                assert conn.send_attitude_target(q, thrust, type_mask=mask)
                data, _addr = peer.sock.recvfrom(65535)
                nbytes += len(data)
                msgs = rx.parse_buffer(data)
                assert len(msgs) == 1 and msgs[0].get_type() == "SET_ATTITUDE_TARGET"
                sent = msgs[0]
                assert sent.get_seq() == i and sent.get_srcComponent() == 191
                assert sent.type_mask == mask and sent.target_system == 1
                assert data == _reference_frame(conn, sent)
            assert conn.counters.sent == 3 and conn._file.mav.seq == 3
            assert conn._file.mav.total_packets_sent == 3
            assert conn._file.mav.total_bytes_sent == nbytes
            assert conn.send_attitude_target([NAN, 0, 0, 0], 0.5) is False
            assert conn.counters.send_rejected == 1 and conn._file.mav.seq == 3
            assert conn.send_attitude_target([1, 0, 0, 0], 0.5, type_mask=263) is False
            assert conn.counters.send_errors == 1 and conn._file.mav.seq == 3
        finally:
            peer.close()
            await conn.close()
    run(main())


def test_signed_setpoint_is_verified_by_the_peer(tmp_path):
    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)

    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0,
                                 signing_key_path=key_file)
        peer = Peer()
        sig = peer.mav.signing
        sig.secret_key, sig.sign_outgoing, sig.link_id = KEY, True, 1
        sig.timestamp = int((time.time() - 1420070400) * 1e5)  # pymavlink's clock (10 us)
        rx = mavlink.MAVLink(None)
        rx.signing.secret_key = KEY
        try:
            await conn.open()
            assert conn._datagram_port is None  # signing: pymavlink's reader
            deliver(conn, peer, peer.pack(heartbeat()))
            assert conn.target_system == 1
            ts0 = conn._file.mav.signing.timestamp
            assert conn.send_attitude_target([1, 0, 0, 0], 0.5)
            data, _addr = peer.sock.recvfrom(65535)
            msgs = rx.parse_buffer(data)
            assert len(msgs) == 1 and msgs[0].get_type() == "SET_ATTITUDE_TARGET", msgs
            assert msgs[0].get_signed() and rx.signing.goodsig_count == 1
            assert conn._file.mav.signing.timestamp == ts0 + 1
            # byte-identical to pymavlink's signed packing at the same state
            tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
            tx.seq = msgs[0].get_seq()
            tx.signing.secret_key, tx.signing.sign_outgoing = KEY, True
            tx.signing.link_id, tx.signing.timestamp = conn._file.mav.signing.link_id, ts0
            sent = msgs[0]
            assert data == codec.encode_set_attitude_target(
                sent.q, sent.thrust, 1, 1, sent.type_mask, sent.time_boot_ms).pack(tx)
        finally:
            peer.close()
            await conn.close()
    run(main())


@pytest.mark.parametrize(("url", "fast"), [("udpin:127.0.0.1:0", True),
                                           ("udp:127.0.0.1:0", True),
                                           ("udpout:127.0.0.1:9", True)])
def test_fast_path_is_for_unsigned_udp(url, fast, tmp_path):
    key_file = tmp_path / "key"
    key_file.write_bytes(KEY)

    async def main():
        for key, off in ((None, False), (key_file, False), (None, True)):
            conn = MavlinkConnection(url, source_system=1, heartbeat_hz=0,
                                     signing_key_path=key, udp_fast_path=not off)
            try:
                await conn.open()
                assert (conn._datagram_port is not None) == (fast and key is None and not off)
            finally:
                await conn.close()
    run(main())


def test_udpout_reads_replies_on_the_fast_path():
    async def main():
        peer = Peer()
        conn = MavlinkConnection(f"udpout:127.0.0.1:{peer.address[1]}", source_system=1,
                                 heartbeat_hz=5.0)
        try:
            await conn.open()
            _data, addr = await asyncio.get_running_loop().run_in_executor(
                None, peer.sock.recvfrom, 65535)  # our heartbeat: the peer learns us
            peer.sock.sendto(peer.pack(heartbeat()) + peer.pack(odometry(1)), addr)
            slot = await conn.next_message(codec.Odometry, 2.0)
            assert slot is not None and slot.value.time_usec == 1001
            assert conn.autopilot is not None
        finally:
            peer.close()
            await conn.close()
    run(main())


def test_kernel_receive_timestamps_give_the_arrival_before_the_wake_up():
    """The fast path reads the kernel's receive timestamp of each datagram: the arrival at
    the host, before the process was woken (the wake-up is ``t_rx_s``). The pymavlink reader
    has none."""
    async def main():
        async with pair() as (fast, slow):
            peer = Peer()
            try:
                assert fast.last_arrival_s is None
                t_send = time.monotonic()
                peer.sock.sendto(peer.pack(odometry(1)), fast.local_address)
                time.sleep(0.05)                 # it has arrived; read 50 ms later
                fast.read_now()
                slot = fast.latest(codec.Odometry)
                arrival = fast.last_arrival_s
                assert slot is not None and arrival is not None
                assert t_send - 1e-3 <= arrival <= t_send + 0.045
                assert slot.t_rx_s - arrival >= 0.045          # the wait is seen
                deliver(fast, peer, peer.pack(odometry(2)))
                assert fast.last_arrival_s > arrival
                assert fast.last_arrival_s <= fast.latest(codec.Odometry).t_rx_s + 1e-6
                # a datagram without a timestamp: none, not the previous datagram's
                fast._file.port.setsockopt(socket.SOL_SOCKET, connection._SO_TIMESTAMPNS, 0)
                deliver(fast, peer, peer.pack(odometry(4)))
                assert fast.latest(codec.Odometry).count == 3 and fast.last_arrival_s is None
                deliver(slow, peer, peer.pack(odometry(3)))
                assert slow.last_arrival_s is None
            finally:
                peer.close()
    run(main())
