"""MavlinkConnection against an in-test pymavlink peer on 127.0.0.1 (bounded counts/time)."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np
import pytest

from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.link.connection import MavlinkConnection

from .peer import FakeAutopilot

NAN = math.nan
KEY = bytes(range(32))


def run(coro, timeout_s=10.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


@contextlib.asynccontextmanager
async def linked(peer_kw=None, **conn_kw):
    """Companion on udpin:127.0.0.1:0, peer sending to it; both closed on exit."""
    conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, **conn_kw)
    peer = None
    try:
        await conn.open()
        peer = FakeAutopilot(**(peer_kw or {})).start(conn.local_address)
        yield conn, peer
    finally:
        if peer is not None:
            peer.close()
        await conn.close()


async def peer_wait(peer, mtype, count=1, timeout_s=2.0):
    """peer.wait_for without blocking the event loop."""
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(None, peer.wait_for, mtype, count, timeout_s)


def odometry(i=0, quality=90):
    cov = np.full((6, 6), NAN)
    np.fill_diagonal(cov, 0.01)
    tri = cov[np.triu_indices(6)].tolist()
    return mavlink.MAVLink_odometry_message(
        1000 + i, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED, i * 0.01, 0, -1,
        [1, 0, 0, 0], 0.5, 0, 0, 0, 0, 0, tri, tri, 0, mavlink.MAV_ESTIMATOR_TYPE_VIO, quality)


def test_discovery_heartbeat_slots_and_counters():
    async def main():
        async with linked() as (conn, peer):
            hb = await conn.wait_autopilot(2.0)
            assert hb is not None and hb.src_system == 1 and hb.src_component == 1
            assert hb.flavour == "px4" and hb.mode_name == "POSCTL"
            assert conn.target_system == 1
            peer.send(odometry(1))
            slot = await conn.next_message(codec.Odometry, 2.0)
            assert slot is not None and slot.value.time_usec == 1001
            latest = conn.latest(codec.Odometry)
            assert latest.count == 1 and latest.value.pos_ned_m[2] == -1
            assert 0.0 <= conn.age_s(codec.Odometry) < 1.0
            assert time.monotonic() - latest.t_rx_s < 1.0
            # the companion heartbeats as component 191, onboard controller, autopilot invalid
            hbs = await peer_wait(peer, "HEARTBEAT")
            assert hbs, "no companion heartbeat"
            m = hbs[0]
            assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
            assert m.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
            assert m.autopilot == mavlink.MAV_AUTOPILOT_INVALID
            # unconsumed type counted as ignored, not as decoded
            peer.send(mavlink.MAVLink_system_time_message(1, 2))
            await asyncio.sleep(0.05)
            c = conn.counters
            assert c.ignored >= 1 and c.decoded >= 2 and c.received >= c.decoded + c.ignored
            assert c.heartbeats_sent >= 1
    run(main())


def test_heartbeat_rate_is_1hz():
    async def main():
        async with linked(heartbeat_hz=1.0) as (_conn, peer):
            await asyncio.sleep(2.3)
            n = len(peer.of_type("HEARTBEAT"))
            assert n in (2, 3, 4), n  # t = 0, 1, 2 s (+ jitter)
    run(main())


def test_wait_autopilot_times_out_without_peer():
    async def main():
        conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0)
        try:
            await conn.open()
            t = time.monotonic()
            assert await conn.wait_autopilot(0.2) is None
            assert time.monotonic() - t < 1.0
            # no autopilot known yet: setpoints are refused, counted, never raised
            assert conn.send_attitude_target([1, 0, 0, 0], 0.5) is False
            assert conn.counters.send_no_peer == 1
        finally:
            await conn.close()
    run(main())


def test_non_autopilot_sources_do_not_fill_the_main_slot():
    async def main():
        async with linked(peer_kw=dict(compid=197, heartbeat_hz=0)) as (conn, peer):
            peer.send(odometry(5))  # a VO component, not the autopilot
            await asyncio.sleep(0.1)
            assert conn.latest(codec.Odometry) is None
            s = conn.latest_from(codec.Odometry, 1, 197)
            assert s is not None and s.value.time_usec == 1005
    run(main())


def test_lockstep_odometry_wakes_setpoint_and_round_trip_latency():
    """The plant sends ODOMETRY and waits for the setpoint: the listener hook answers."""
    n_cycles = 200

    async def main():
        async with linked() as (conn, peer):
            assert await conn.wait_autopilot(2.0) is not None

            def on_odom(od, t_rx):
                conn.send_attitude_target([1, 0, 0, 0], 0.5 + od.time_usec * 1e-6)

            conn.subscribe(codec.Odometry, on_odom)
            rtts = []
            for i in range(n_cycles):
                t0 = time.perf_counter()
                peer.send(odometry(i))
                got = await peer_wait(peer, "SET_ATTITUDE_TARGET", i + 1)
                assert len(got) >= i + 1, f"no setpoint for cycle {i}"
                rtts.append(time.perf_counter() - t0)
            sp = peer.of_type("SET_ATTITUDE_TARGET")[-1]
            assert sp.get_srcComponent() == 191 and sp.target_system == 1
            assert sp.type_mask == codec.DEFAULT_ATTITUDE_TYPE_MASK
            assert sp.thrust == pytest.approx(0.5 + (1000 + n_cycles - 1) * 1e-6, abs=1e-6)
            assert conn.latest(codec.Odometry).count == n_cycles
            p50, p99 = np.percentile(rtts, [50, 99]) * 1e6
            print(f"lockstep ODOMETRY->SET_ATTITUDE_TARGET rtt: p50 {p50:.0f} us p99 {p99:.0f} us")
            assert p50 < 20_000
    run(main(), timeout_s=30)


def test_command_ack_accept_fail_in_progress_retry_and_timeout():
    async def main():
        peer_kw = dict(
            ack_results={mavlink.MAV_CMD_NAV_LAND: mavlink.MAV_RESULT_DENIED},
            ack_in_progress_first={mavlink.MAV_CMD_COMPONENT_ARM_DISARM},
            ignore_first={mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: 1,
                          mavlink.MAV_CMD_DO_SET_MODE: 99},
        )
        async with linked(peer_kw=peer_kw) as (conn, peer):
            await conn.wait_autopilot(2.0)
            ack = await conn.arm(True, timeout_s=0.5)
            assert ack is not None and ack.accepted and not ack.in_progress
            ack = await conn.land(timeout_s=0.5)
            assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
            # first one ignored: the retry (confirmation 1) is acknowledged
            ack = await conn.request_message_interval(331, 100.0, timeout_s=0.2)
            assert ack is not None and ack.accepted
            sent = [m for m in peer.of_type("COMMAND_LONG") if m.command == 511]
            assert [m.confirmation for m in sent] == [0, 1]
            assert sent[0].param2 == pytest.approx(10_000)
            t = time.monotonic()
            assert await conn.set_offboard_mode(timeout_s=0.1) is None  # never acknowledged
            assert time.monotonic() - t < 1.0
    run(main())


@pytest.mark.parametrize(("autopilot", "custom0", "param2", "mode_name"), [
    (mavlink.MAV_AUTOPILOT_PX4, 3 << 16, 6, "OFFBOARD"),
    (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 20, "GUIDED_NOGPS"),
])
def test_offboard_handshake_per_flavour(autopilot, custom0, param2, mode_name):
    async def main():
        async with linked(peer_kw=dict(autopilot=autopilot, custom_mode=custom0)) as (conn, peer):
            hb = await conn.wait_autopilot(2.0)
            assert not hb.in_offboard
            ack = await conn.set_offboard_mode(timeout_s=0.5)
            assert ack is not None and ack.accepted
            cmd = peer.of_type("COMMAND_LONG")[-1]
            assert (cmd.command, cmd.param1, cmd.param2) == (176, 1, param2)
            for _ in range(50):
                await asyncio.sleep(0.02)
                if conn.autopilot.in_offboard:
                    break
            assert conn.autopilot.mode_name == mode_name and conn.autopilot.in_offboard
    run(main())


def test_acks_addressed_to_another_system_or_component_are_not_ours():
    """The autopilot answers a GCS's command (target 255) or another onboard component's: a
    listener, ``latest`` and a waiting command never take it for ours (an ack of a GCS's
    DO_SET_MODE once marked the daemon's OFFBOARD request and hand-back as acknowledged)."""
    async def main():
        async with linked(peer_kw=dict(ignore_first={mavlink.MAV_CMD_DO_SET_MODE: 99})) as (
                conn, peer):
            await conn.wait_autopilot(2.0)
            seen = []
            conn.subscribe(codec.CommandAck, lambda v, t: seen.append((v.target_system,
                                                                       v.target_component)))
            waiting = asyncio.ensure_future(conn.set_offboard_mode(timeout_s=0.6))
            await asyncio.sleep(0.1)
            for target in ((255, 190), (1, 100)):      # a GCS; another component of ours
                peer.send(mavlink.MAVLink_command_ack_message(
                    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, 0, 0, *target))
            assert await waiting is None                # never acknowledged to us
            assert seen == [] and conn.latest(codec.CommandAck) is None
            for target in ((1, 191), (0, 0)):           # ours; not filled in (MAVLink 1)
                peer.send(mavlink.MAVLink_command_ack_message(
                    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED, 0, 0, *target))
            for _ in range(100):
                if len(seen) == 2:
                    break
                await asyncio.sleep(0.01)
            assert seen == [(1, 191), (0, 0)]
    run(main())


def test_malformed_and_decode_errors_are_counted_not_raised():
    async def main():
        async with linked(peer_kw=dict(heartbeat_hz=0)) as (conn, peer):
            good = odometry(1).pack(peer.mav)
            bad_crc = bytearray(good)
            bad_crc[-1] ^= 0xFF
            peer.send_raw(bytes(bad_crc))
            peer.send_raw(b"\x00garbage-not-mavlink")
            flu = mavlink.MAVLink_odometry_message(
                1, mavlink.MAV_FRAME_LOCAL_FLU, mavlink.MAV_FRAME_BODY_FRD, 0, 0, 0, [1, 0, 0, 0],
                0, 0, 0, 0, 0, 0, [NAN] * 21, [NAN] * 21, 0, 0, 100)
            peer.send(flu)
            peer.send(odometry(2))
            assert await conn.next_message(codec.Odometry, 2.0) is not None
            c = conn.counters
            assert c.dropped_malformed >= 2, c
            assert c.decode_errors == 1, c
            assert conn.latest(codec.Odometry).value.time_usec == 1002
    run(main())


def test_invalid_setpoint_and_socket_error_are_counted_not_raised():
    async def main():
        async with linked() as (conn, _peer):
            await conn.wait_autopilot(2.0)
            assert conn.send_attitude_target([NAN, 0, 0, 0], 0.5) is False
            assert conn.counters.send_rejected == 1
            conn._file.port.close()  # simulate a dead socket under the loop
            assert conn.send_attitude_target([1, 0, 0, 0], 0.5) is False
            assert conn.counters.send_errors >= 1
    run(main())


def test_udpout_to_a_listening_autopilot():
    async def main():
        peer = FakeAutopilot(heartbeat_hz=0).start(None)  # learns our address from our packets
        conn = MavlinkConnection(f"udpout:127.0.0.1:{peer.address[1]}", source_system=1,
                                 heartbeat_hz=5.0)
        try:
            await conn.open()
            assert await peer_wait(peer, "HEARTBEAT")
            peer.send(peer.heartbeat())
            hb = await conn.wait_autopilot(2.0)
            assert hb is not None and hb.flavour == "px4"
            assert conn.send_attitude_target([1, 0, 0, 0], 0.4)
            await peer_wait(peer, "SET_ATTITUDE_TARGET")
            assert peer.of_type("SET_ATTITUDE_TARGET")
        finally:
            peer.close()
            await conn.close()
    run(main())


def test_signing_refuses_unsigned_and_accepts_signed(tmp_path):
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex() + "\n")

    async def main():
        # unsigned autopilot: everything refused and counted, no discovery
        async with linked(peer_kw=dict(heartbeat_hz=50), signing_key_path=key_file) as (conn, _):
            assert await conn.wait_autopilot(0.3) is None
            assert conn.counters.unsigned_refused >= 5
            assert conn.counters.decoded == 0
        # wrongly keyed autopilot: bad signatures
        async with linked(peer_kw=dict(heartbeat_hz=50, signing_key=bytes(32)),
                          signing_key_path=key_file) as (conn, _):
            assert await conn.wait_autopilot(0.3) is None
            assert conn.counters.bad_signature >= 5 and conn.counters.decoded == 0
        # same key: accepted, and our outgoing traffic is signed
        async with linked(peer_kw=dict(signing_key=KEY), signing_key_path=key_file) as (conn,
                                                                                        peer):
            assert await conn.wait_autopilot(2.0) is not None
            assert conn.counters.unsigned_refused == 0
            hbs = await peer_wait(peer, "HEARTBEAT")
            assert hbs and hbs[0].get_signed()
            assert peer.rx.signing.goodsig_count >= 1
    run(main(), timeout_s=15)


def test_signing_key_file_formats(tmp_path):
    from repc_companion.link.signing import load_signing_key

    (tmp_path / "raw").write_bytes(KEY)
    (tmp_path / "hex").write_text("  " + KEY.hex().upper() + "\n")
    (tmp_path / "bad").write_text("too short")
    assert load_signing_key(tmp_path / "raw") == KEY
    assert load_signing_key(tmp_path / "hex") == KEY
    with pytest.raises(ValueError, match=r"link\.signing_key: .* 32 raw bytes or 64 hex"):
        load_signing_key(tmp_path / "bad")
    for missing in (tmp_path / "none", tmp_path):           # no file; a directory
        with pytest.raises(ValueError, match=r"^link.signing_key: cannot read '.*' \("):
            load_signing_key(missing)


def test_tcp_link_loss_does_not_spin_or_block_and_reconnects():
    import socket as _socket

    srv = _socket.socket(_socket.AF_INET, _socket.SOCK_STREAM)
    srv.setsockopt(_socket.SOL_SOCKET, _socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    srv.setblocking(False)
    port = srv.getsockname()[1]
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                           1, 6 << 16, 4, 3)

    async def accept():
        loop = asyncio.get_running_loop()
        client, _ = await loop.sock_accept(srv)
        return client

    async def main():
        conn = MavlinkConnection(f"tcp:127.0.0.1:{port}", source_system=1, heartbeat_hz=0,
                                 reconnect_interval_s=0.3)
        clients = []
        try:
            accepting = asyncio.ensure_future(accept())
            await conn.open()
            c1 = await asyncio.wait_for(accepting, 2.0)
            clients.append(c1)
            c1.sendall(hb.pack(ap))
            assert await conn.wait_autopilot(2.0) is not None
            calls = 0
            real = conn._on_readable

            def counting():
                nonlocal calls
                calls += 1
                real()

            conn._on_readable = counting
            conn._unregister_reader()
            conn._register_reader()
            accepting = asyncio.ensure_future(accept())
            c1.close()  # the autopilot goes away: EOF
            # the loop stays responsive while the link is down
            for _ in range(20):
                if conn.counters.disconnects:
                    break
                await asyncio.sleep(0.01)
            assert conn.counters.disconnects == 1 and not conn.link_up
            assert conn.send_attitude_target([1, 0, 0, 0], 0.5) is False  # link down: counted
            t = time.monotonic()
            await asyncio.sleep(0.1)
            assert time.monotonic() - t < 0.3  # the loop is not blocked
            assert calls < 20, calls  # and the EOF socket is not spinning the reader
            c2 = await asyncio.wait_for(accepting, 3.0)
            clients.append(c2)
            for _ in range(100):
                if conn.link_up:
                    break
                await asyncio.sleep(0.01)
            assert conn.link_up and conn.counters.reconnects == 1
            n0 = conn.latest(codec.Heartbeat).count
            c2.sendall(hb.pack(ap))
            for _ in range(100):
                if conn.latest(codec.Heartbeat).count > n0:
                    break
                await asyncio.sleep(0.01)
            assert conn.latest(codec.Heartbeat).count == n0 + 1
        finally:
            await conn.close()
            for c in clients:
                c.close()
            srv.close()
    run(main())


def _counting_reader(conn) -> list[int]:
    """Count the stream reader's wake-ups from now on ([n])."""
    calls = [0]
    real = conn._on_readable

    def counting():
        calls[0] += 1
        real()

    conn._on_readable = counting
    conn._unregister_reader()
    conn._register_reader()
    return calls


HB = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                       1, 6 << 16, 4, 3)


def test_tcpin_client_gone_does_not_spin_and_the_next_client_is_heard():
    """pymavlink's tcpin keeps a closed client's socket (always readable, no data): the
    reader goes back to the listening socket, and the next client's messages arrive."""
    import socket as _socket

    async def main():
        conn = MavlinkConnection("tcpin:127.0.0.1:0", source_system=1, heartbeat_hz=0)
        await conn.open()
        port = conn._file.listen.getsockname()[1]
        ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        loop = asyncio.get_running_loop()
        try:
            c1 = _socket.create_connection(("127.0.0.1", port))
            c1.sendall(HB.pack(ap))
            assert await conn.wait_autopilot(2.0) is not None
            calls = _counting_reader(conn)
            c1.close()                                   # the client goes away: EOF
            await asyncio.sleep(0.5)
            assert conn.counters.disconnects == 1 and calls[0] < 20, calls
            c2 = await loop.run_in_executor(None, _socket.create_connection,
                                            ("127.0.0.1", port))
            n0 = conn.latest(codec.Heartbeat).count
            for _ in range(200):
                c2.sendall(HB.pack(ap))
                await asyncio.sleep(0.01)
                if conn.latest(codec.Heartbeat).count > n0:
                    break
            assert conn.latest(codec.Heartbeat).count > n0
            c2.close()
        finally:
            await conn.close()
    run(main())


def test_serial_hang_up_does_not_spin_and_the_device_is_tried_again():
    """A serial device that hangs up (USB unplugged, the autopilot rebooting on ttyACM): the
    reader stops (the descriptor stays readable, every read fails), and reopening the device
    is tried every reconnect interval (a pty does not come back: the attempts fail)."""
    import os

    pytest.importorskip("serial")

    async def main():
        master, slave = os.openpty()
        path = os.ttyname(slave)
        conn = MavlinkConnection(path, source_system=1, heartbeat_hz=0,
                                 reconnect_interval_s=0.2)
        ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        await conn.open()
        try:
            os.write(master, HB.pack(ap))
            assert await conn.wait_autopilot(2.0) is not None
            calls = _counting_reader(conn)
            os.close(master)                              # hang-up
            os.close(slave)
            await asyncio.sleep(0.6)
            assert conn.counters.disconnects == 1 and not conn.link_up
            assert calls[0] < 20 and conn.counters.recv_errors < 20, (calls, conn.counters)
            assert conn.last_error.startswith("reconnect:"), conn.last_error
        finally:
            await conn.close()
    run(main())


def test_close_during_a_hanging_reconnect_does_not_hold_up_the_exit():
    """A reconnect to an unreachable peer blocks in connect() for minutes (SYN retries; here a
    full listen queue drops the SYN). close() and asyncio.run must return at once: the attempt
    runs in a daemon thread of its own, not in the executor asyncio.run waits for."""
    import socket as _socket
    import threading

    srv = _socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(0)
    port = srv.getsockname()[1]
    fillers, done = [], threading.Event()

    async def main():
        conn = MavlinkConnection(f"tcp:127.0.0.1:{port}", 1, heartbeat_hz=0,
                                 reconnect_interval_s=0.1)
        await conn.open()
        peer, _ = srv.accept()
        for _ in range(4):                 # fill the listen queue: the next SYN is dropped
            s = _socket.socket()
            s.setblocking(False)
            with contextlib.suppress(BlockingIOError):
                s.connect(("127.0.0.1", port))
            fillers.append(s)
        await asyncio.sleep(0.2)
        peer.close()                       # the autopilot goes away; a reconnect hangs
        for _ in range(100):
            if conn._reconnecting:
                break
            await asyncio.sleep(0.01)
        await asyncio.sleep(0.3)
        assert conn.counters.disconnects == 1 and conn._reconnecting
        await conn.close()

    def runner():
        asyncio.run(main())
        done.set()

    t0 = time.monotonic()
    threading.Thread(target=runner, daemon=True).start()
    try:
        assert done.wait(10.0), "asyncio.run did not return: the exit waits for the connect"
        assert time.monotonic() - t0 < 5.0
    finally:
        for s in fillers:
            s.close()
        srv.close()


def test_poll_fallback_without_selectable_descriptor():
    class NoFd(MavlinkConnection):
        def _register_reader(self):  # as for a link pymavlink gives no fd for
            self._reader_fd = None

    async def main():
        conn = NoFd("udpin:127.0.0.1:0", source_system=1, poll_interval_s=0.002)
        peer = None
        try:
            await conn.open()
            peer = FakeAutopilot().start(conn.local_address)
            assert await conn.wait_autopilot(2.0) is not None
            peer.send(odometry(3))
            assert await conn.next_message(codec.Odometry, 2.0) is not None
        finally:
            if peer is not None:
                peer.close()
            await conn.close()
    run(main())


def test_bounded_drain_gets_everything_incl_several_messages_per_datagram():
    async def main():
        async with linked(peer_kw=dict(heartbeat_hz=0), max_msgs_per_wakeup=1) as (conn, peer):
            bufs = []
            for i in range(30):
                buf = odometry(i).pack(peer.mav)
                peer.mav.seq = (peer.mav.seq + 1) % 256
                bufs.append(buf)
            for j in range(0, 30, 3):  # three MAVLink packets in each datagram
                peer.send_raw(b"".join(bufs[j:j + 3]))
            for _ in range(200):
                s = conn.latest_from(codec.Odometry, 1, 1)
                if s is not None and s.count == 30:
                    break
                await asyncio.sleep(0.01)
            s = conn.latest_from(codec.Odometry, 1, 1)
            assert s is not None and s.count == 30 and s.value.time_usec == 1029
            assert conn.counters.dropped_malformed == 0
    run(main())
