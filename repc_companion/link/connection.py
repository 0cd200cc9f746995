"""Asyncio MAVLink 2 connection to the autopilot (the daemon's MAVLink edge).

Receiving never blocks the event loop: the pymavlink socket is non-blocking and is drained by
an ``add_reader`` callback (at most ``max_msgs_per_wakeup`` messages per wake-up), so a new
ODOMETRY is decoded and handed to listeners in the same loop iteration it arrives in, without
a thread hop. Links without a pollable descriptor fall back to polling every
``poll_interval_s``.

UDP links (``udpin:``, ``udpout:``, ``udp:``) with signing off take the fast path: the reader
receives the datagrams itself (``recvfrom`` until the socket is empty or the budget is used;
a ``udpin`` peer is learned as pymavlink's reader learns it) and :mod:`.frames` frames each
datagram, checks the CRC and decodes the hot messages (ODOMETRY, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED(_COV), EKF_STATUS_REPORT, HEARTBEAT) straight into the codec dataclasses;
every other frame (other ids, MAVLink 1) is parsed and posted by pymavlink as before.
pymavlink's per-source sequence statistics (``packet_loss()``) and receive totals are kept;
its per-system message cache (``messages``, ``sysid_state``) sees only the handed-over frames.
With signing on, TCP and serial links pymavlink's reader runs (it verifies signatures).
SET_ATTITUDE_TARGET is packed by :func:`.frames.set_attitude_target_frame` (byte-identical to
pymavlink's packing, signed or not).

What the daemon gets:

* latest-value slots per consumed message type (:meth:`latest`) with the monotonic receive
  time and a per-type count; the main slot holds what the autopilot (target system,
  component 1) sent; :meth:`latest_from` gives any other source;
* listeners (:meth:`subscribe`) called synchronously on arrival, e.g. to wake the control
  cycle on ODOMETRY (lockstep SITL sends the state and waits for the setpoint), and
  :meth:`next_message` to await the next one;
* :class:`LinkCounters`: received, decoded, ignored, dropped-malformed, unsigned-refused,
  bad-signature, decode errors, send errors ...;
* 1 Hz heartbeats as MAV_TYPE_ONBOARD_CONTROLLER from component 191;
* autopilot discovery (:meth:`wait_autopilot`), parameter reads (:meth:`read_param`),
  commands with COMMAND_ACK
  (:meth:`command`), message intervals, attitude setpoints (:meth:`send_attitude_target`:
  non-blocking, never raises; failures are counted and reported by the return value);
* optional MAVLink 2 signing from a key file; unsigned or badly signed incoming messages are
  then refused and counted.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import logging
import socket
import struct
import sys
import termios
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

from . import codec, frames
from . import odometry_native as _odometry_native
from ._mav import mavlink, mavutil
from .signing import load_signing_key

log = logging.getLogger(__name__)

UDP_MAX_DATAGRAM = 65535  # pymavlink's UDP_MAX_PACKET_LEN
# Kernel receive timestamps (Linux SO_TIMESTAMPNS: a struct timespec on CLOCK_REALTIME per
# datagram) for the state-in latency measured from the datagram's arrival at the host. The
# timespec is two C longs (8 bytes each on 64-bit, 4 on 32-bit ARM such as the ODROID-XU4).
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
_TIMESPEC = struct.Struct("@ll")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0
_RADIO_SOURCE = (ord("3"), ord("D"))  # 3DR radio: pymavlink leaves it out of the loss count
_ODOMETRY_ID = mavlink.MAVLink_odometry_message.id

Listener = Callable[[object, float], None]


#: SET_ATTITUDE_TARGET type_mask ignoring body rates, throttle and attitude (a lockstep tick)
LOCKSTEP_TICK_MASK = 1 | 2 | 4 | 64 | 128
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)


@dataclass(slots=True)
class Slot:
    """Latest value of one message type: ``value``, monotonic receive time, count so far."""

    value: object
    t_rx_s: float
    count: int


@dataclass(slots=True)
class LinkCounters:
    """Counters of the connection (monotonically increasing)."""

    received: int = 0  # every message object the parser produced, malformed included
    decoded: int = 0  # turned into one of our dataclasses
    ignored: int = 0  # well-formed but of a type the daemon does not consume
    dropped_malformed: int = 0  # BAD_DATA (CRC, framing, length) other than signature refusals
    unsigned_refused: int = 0  # signing on, message unsigned
    bad_signature: int = 0  # signing on, signature/timestamp wrong
    decode_errors: int = 0  # consumed type that could not be represented (e.g. frame)
    recv_errors: int = 0  # socket errors while reading
    disconnects: int = 0  # TCP link lost (EOF/reset); reconnection runs off the loop
    reconnects: int = 0  # TCP link re-established
    listener_errors: int = 0  # exceptions raised by subscribe() callbacks
    sent: int = 0
    send_errors: int = 0  # socket errors while writing (never raised)
    send_no_peer: int = 0  # nothing to send to yet (udpin before any packet; no target)
    send_rejected: int = 0  # invalid setpoint refused by the encoder
    heartbeats_sent: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class MavlinkConnection:
    """MAVLink 2 link over a pymavlink URL (``udpin:``, ``udpout:``, ``tcp:``, serial device).

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``"udpin:127.0.0.1:14540"``.
    source_system : int
        Our system id (usually the autopilot's, so the autopilot accepts our setpoints).
    source_component : int
        191 = MAV_COMP_ID_ONBOARD_COMPUTER.
    signing_key_path : path or None
        32-byte key file (raw or hex). When given, outgoing messages are signed and unsigned
        incoming messages are refused and counted.
    target_system : int or None
        Autopilot system id; None = the first autopilot heartbeat (component 1) found.
    target_component : int
        Autopilot component id (1).
    heartbeat_hz : float
        Companion heartbeat rate; 0 disables.
    baud : int
        Serial links only.
    max_msgs_per_wakeup : int
        Bound on the work one reader wake-up does before yielding to the loop (32 messages
        are ~2 ms of parsing and decoding here).
    poll_interval_s : float
        Polling period for links without a selectable descriptor.
    reconnect_interval_s : float
        TCP only: period of reconnection attempts after the link was lost (each attempt
        runs in a worker thread; the loop never waits for it).
    clock : callable
        Monotonic seconds (injectable for tests).
    udp_fast_path : bool
        Read UDP links without signing through :mod:`.frames` (default); False keeps
        pymavlink's reader (for comparisons).
    """

    def __init__(
        self,
        url: str,
        source_system: int,
        source_component: int = codec.COMPANION_COMPONENT_ID,
        signing_key_path=None,
        *,
        target_system: int | None = None,
        target_component: int = codec.AUTOPILOT_COMPONENT_ID,
        heartbeat_hz: float = 1.0,
        baud: int = 921600,
        max_msgs_per_wakeup: int = 32,
        poll_interval_s: float = 0.002,
        reconnect_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        udp_fast_path: bool = True,
    ):
        self.url = url
        self.source_system = int(source_system)
        self.source_component = int(source_component)
        self.target_system = target_system
        self.target_component = int(target_component)
        self.heartbeat_hz = float(heartbeat_hz)
        self.counters = LinkCounters()
        self.autopilot: codec.Heartbeat | None = None
        self.last_error: str = ""
        self._signing_key = load_signing_key(signing_key_path) if signing_key_path else None
        self._baud = baud
        self._max_per_wakeup = max(1, int(max_msgs_per_wakeup))
        self._poll_interval_s = poll_interval_s
        self._reconnect_interval_s = reconnect_interval_s
        self._reconnecting = False
        self.link_up = False
        self._clock = clock
        self._t0 = clock()
        self._file = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reader_fd: int | None = None
        self._tasks: list[asyncio.Task] = []
        self._slots: dict[type, Slot] = {}
        self._slots_by_src: dict[tuple[type, int, int], Slot] = {}
        self._listeners: dict[type, list[Listener]] = {}
        self._read_done_cbs: list[Callable[[], None]] = []
        self._autopilot_waiters: list[asyncio.Future] = []
        self._ack_queues: dict[int, list[asyncio.Queue]] = {}
        self._badsig_seen = 0
        self._udp_dest: tuple[str, int] | None = None
        self._udp_fast_path = bool(udp_fast_path)
        self._udp_port: socket.socket | None = None  # UDP socket we send on
        self._datagram_port: socket.socket | None = None  # UDP socket we read (fast path)
        self._closed = False
        self._defer_ids: frozenset[int] = frozenset()  # hot ids built after read-done
        # The wake-up's work after the read-done callbacks, in arrival order (set_eager):
        # (function, arguments) - building a hot message, handing a frame to pymavlink,
        # booking the sequence numbers of our frames.
        self._deferred: list[tuple] = []
        self._fionread = bytearray(4)  # FIONREAD's answer (_datagram_waiting)

    def set_eager(self, classes) -> None:
        """Decode only these codec classes (plus HEARTBEAT) before the read-done callbacks;
        the other hot messages of a wake-up (e.g. ATTITUDE_QUATERNION next to the state
        sample) are checked and unpacked in arrival order as always, but their dataclass is
        built, stored and handed to the listeners right after the callbacks, in the same
        wake-up: off the state-in -> setpoint-out path. So are the frames for pymavlink
        (e.g. the 1 Hz SYS_STATUS and EXTENDED_SYS_STATE packed with a state sample: its
        parser costs ~0.3 ms there, cold) and the sequence statistics of our frames, in
        arrival order. ``None``: everything eager (the default). Counters, slots and
        sequence statistics are the same either way."""
        if classes is None:
            self._defer_ids = frozenset()
        else:
            self._defer_ids = frames.HOT_MESSAGE_IDS - frames.hot_ids(
                {*classes, codec.Heartbeat})
        self._odometry_eager = _ODOMETRY_ID not in self._defer_ids

    _odometry_eager = True   # ODOMETRY is built in the wake-up (not deferred)

    # ------------------------------------------------------------------ lifecycle

    async def open(self) -> MavlinkConnection:
        """Open the link (in a worker thread: TCP connect may retry), start reader + heartbeat."""
        self._loop = asyncio.get_running_loop()
        self._file = await asyncio.to_thread(
            mavutil.mavlink_connection, self.url, baud=self._baud,
            source_system=self.source_system, source_component=self.source_component,
            autoreconnect=False,  # pymavlink's reconnect sleeps in the caller: we do our own
        )
        f = self._file
        self.link_up = True
        if isinstance(f, mavutil.mavudp):
            self._udp_port = f.port
            if not f.udp_server:
                host, port = f.destination_addr
                self._udp_dest = (socket.gethostbyname(host), int(port))
            if self._udp_fast_path and self._signing_key is None and not f.broadcast:
                self._datagram_port = f.port
                self._kernel_stamps = self._enable_stamps(f.port)
        if self._signing_key is not None:
            f.setup_signing(self._signing_key, sign_outgoing=True,
                            allow_unsigned_callback=self._refuse_unsigned)
        self._register_reader()
        if self._reader_fd is None:
            self._tasks.append(asyncio.create_task(self._poll_loop(), name="mavlink-poll"))
        if self.heartbeat_hz > 0:
            self._tasks.append(asyncio.create_task(self._heartbeat_loop(), name="mavlink-hb"))
        return self

    async def close(self) -> None:
        """Stop heartbeats and reading, fail pending waits, close the socket. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._unregister_reader()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        for fut in self._autopilot_waiters:
            if not fut.done():
                fut.cancel()
        if self._file is not None:
            try:
                self._file.close()
            except Exception as e:  # closing must not raise
                self.last_error = f"close: {e!r}"

    async def __aenter__(self) -> MavlinkConnection:
        return await self.open()

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Bound (host, port) of the socket, e.g. for ``udpin:127.0.0.1:0``; None if none."""
        port = getattr(self._file, "port", None)
        try:
            return port.getsockname() if port is not None else None
        except OSError:
            return None

    # ------------------------------------------------------------------ receiving

    def _reader(self) -> Callable[[], None]:
        return self._on_datagrams if self._datagram_port is not None else self._on_readable

    def _register_reader(self) -> None:
        fd = getattr(self._file, "fd", None)
        if fd is None or self._loop is None:
            return
        try:
            self._loop.add_reader(fd, self._reader())
            self._reader_fd = fd
        except (OSError, ValueError, NotImplementedError) as e:
            self.last_error = f"add_reader: {e!r}"
            self._reader_fd = None

    def _unregister_reader(self) -> None:
        if self._reader_fd is not None and self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._reader_fd)
        self._reader_fd = None

    async def _poll_loop(self) -> None:
        read = self._reader()
        while True:
            read()
            await asyncio.sleep(self._poll_interval_s)

    def read_now(self) -> None:
        """Run the reader once, now, as the loop does when the socket is readable (for
        benchmarks and tests; the registered reader keeps running as well)."""
        self._reader()()

    @staticmethod
    def _enable_stamps(port) -> bool:
        """Ask the kernel for receive timestamps on the UDP fast path (False if it cannot)."""
        if _SO_TIMESTAMPNS is None or not _ANC_SIZE:
            return False
        try:
            port.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        except OSError:
            return False
        return True

    _kernel_stamps = False
    _last_stamp: bytes | None = None   # the last datagram's raw receive timestamp

    @property
    def last_arrival_s(self) -> float | None:
        """The kernel's arrival time of the last datagram read (the link clock's seconds),
        None without a timestamp. ``t_rx_s`` of its messages is the wake-up's. Converted
        when asked (after the send), not in the reader: the wall clock's offset to the link
        clock is read then (a wall-clock step in between would show as one wrong sample)."""
        stamp = self._last_stamp
        if stamp is None or len(stamp) < _TIMESPEC.size:
            return None
        sec, ns = _TIMESPEC.unpack_from(stamp)
        return self._clock() - (time.time() - (sec + ns * 1e-9))

    def _on_datagrams(self) -> None:
        """The UDP fast-path reader, then the read-done callbacks."""
        try:
            self._read_datagrams()
        finally:
            self._read_done()
            if self._deferred:
                self._run_deferred()

    def _run_deferred(self) -> None:
        """This wake-up's deferred work (``set_eager``), in arrival order."""
        todo, self._deferred = self._deferred, []
        for fn, args in todo:
            fn(*args)

    def _build_one(self, build, args, data: bytes, a: int, t_rx: float) -> None:
        """A deferred hot message: its dataclass, then slots and listeners."""
        try:
            value = build(*args)
        except Exception as e:  # DecodeError or a broken field: never into the loop
            self.counters.decode_errors += 1
            self.last_error = f"decode {frames.message_name(data, a)}: {e!r}"
            return
        self._accept(value, t_rx)

    def _read_datagrams(self) -> None:
        """Reader of the UDP fast path: whole datagrams, framed and decoded by :mod:`.frames`.

        At most ``max_msgs_per_wakeup`` frames per wake-up (a datagram is always finished);
        what is left stays in the socket, which wakes the selector again. With a selector,
        FIONREAD says whether another datagram waits (a zero-length one is read at the next
        wake-up): no failing ``recvfrom`` and its exception on the latency path.
        """
        t_wake = self._clock()  # every message of this wake-up gets the wake-up time
        port = self._datagram_port
        f = self._file
        budget = self._max_per_wakeup
        selected = self._reader_fd is not None
        stamps = self._kernel_stamps
        while budget > 0:
            try:
                if stamps:
                    data, anc, _flags, addr = port.recvmsg(UDP_MAX_DATAGRAM, _ANC_SIZE)
                    # (none for this datagram: no stale time of an earlier one either)
                    self._last_stamp = anc[0][2] if anc else None
                else:
                    data, addr = port.recvfrom(UDP_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return  # drained (a refused earlier send is ignored, as pymavlink does)
            except OSError as e:  # socket trouble: count, never propagate into the loop
                self.counters.recv_errors += 1
                self.last_error = f"recv: {e!r}"
                return
            if f.udp_server:  # learn the peer as pymavlink's mavudp.recv does
                f.clients.add(addr)
                f.clients_last_alive[addr] = time.time()
            try:
                budget -= self._on_datagram(data, t_wake)
            except Exception as e:  # a bug of ours must not stop the loop either
                self.counters.recv_errors += 1
                self.last_error = f"recv: {e!r}"
                budget -= 1
            if selected and not self._datagram_waiting(port):
                return
        if self._reader_fd is None and self._loop is not None and not self._closed:
            self._loop.call_soon(self._on_datagrams)  # polled link: go on after the others

    def _datagram_waiting(self, port) -> bool:
        """Whether the socket holds another (non-empty) datagram (FIONREAD: the size of the
        next one); True when it cannot tell (then ``recvfrom`` finds out)."""
        buf = self._fionread
        try:
            fcntl.ioctl(port.fileno(), termios.FIONREAD, buf)
        except OSError:
            return True
        return any(buf)

    def _on_datagram(self, data: bytes, t_rx: float) -> int:
        """Handle one datagram's frames; returns how many chunks it had."""
        c = self.counters
        scan = frames.scan()  # framing and checks in C (None: in Python, per frame below)
        chunks = scan(data, self._odometry_eager) if scan is not None else None
        if chunks is None:
            chunks = [(kind, a, b, None, None) for kind, a, b in frames.split_frames(data)]
        handed = handed_bytes = errors = 0  # frames and bytes for pymavlink, malformed of ours
        seqs: list[int] = []  # our frames, for the sequence statistics (after the listeners)
        for kind, a, b, status, value in chunks:
            if kind == frames.V2:
                try:
                    if status is None:
                        status, value = frames.decode_frame(data, a, self._defer_ids)
                    elif status == frames.CHECKED:
                        status, value = frames.decode_checked(data, a, self._defer_ids)
                except Exception as e:  # DecodeError or a broken field: never into the loop
                    c.received += 1
                    c.decode_errors += 1
                    self.last_error = f"decode {frames.message_name(data, a)}: {e!r}"
                    seqs.append(a)
                    continue
                if status == frames.DECODED:
                    c.received += 1
                    seqs.append(a)
                    self._accept(value, t_rx)
                    continue
                if status == frames.DEFERRED:
                    c.received += 1
                    seqs.append(a)
                    self._deferred.append((self._build_one, (*value, data, a, t_rx)))
                    continue
                if status != frames.NOT_HOT:  # bad CRC or incompat flags
                    c.received += 1
                    c.dropped_malformed += 1
                    errors += 1
                    continue
            elif kind != frames.V1:  # garbage or a truncated frame
                c.received += 1
                c.dropped_malformed += 1
                errors += 1
                continue
            if seqs:  # in arrival order with what pymavlink counts itself
                self._later(self._count_seqs, data, seqs)
                seqs = []
            handed += 1
            handed_bytes += b - a
            self._later(self._hand_over, data[a:b], t_rx)
        if seqs:
            self._later(self._count_seqs, data, seqs)
        mav = self._file.mav  # pymavlink's receive totals (it counts the handed-over frames)
        mav.total_bytes_received += len(data) - handed_bytes
        mav.total_packets_received += len(chunks) - handed
        mav.total_receive_errors += errors
        return len(chunks)

    def _later(self, fn, *args) -> None:
        """``fn(*args)`` after the read-done callbacks with the rest of the deferred work,
        in arrival order (``set_eager``); now when everything is eager."""
        if self._defer_ids:
            self._deferred.append((fn, args))
        else:
            fn(*args)

    def _count_seqs(self, data: bytes, starts: list[int]) -> None:
        """pymavlink's per-source sequence statistics (``last_seq``, ``mav_loss``,
        ``mav_count`` of ``mavfile.post_message``) for frames it does not see."""
        f = self._file
        last_seq = f.last_seq
        for a in starts:
            src = (data[a + 5], data[a + 6])
            if src == _RADIO_SOURCE:
                continue
            seq = data[a + 4]
            last = last_seq.get(src, -1)
            if last != -1 and seq != (last + 1) % 256:
                f.mav_loss += (seq - last - 1) % 256
            last_seq[src] = seq
            f.mav_count += 1

    def _hand_over(self, frame: bytes, t_rx: float) -> None:
        """A whole frame the fast path does not decode: pymavlink parses (CRC, signature
        flags, BAD_DATA), counts and posts it as its own reader does; then :meth:`_handle`."""
        f = self._file
        mav = f.mav
        try:
            msg = mav.parse_char(frame)
            if msg is not None:
                f.post_message(msg)
        except Exception as e:  # never into the loop
            self.counters.recv_errors += 1
            self.last_error = f"recv: {e!r}"
            msg = None
        if mav.buf_len():  # nothing of one frame is ever carried over to the next datagram
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        if msg is not None:
            self._handle(msg, t_rx)

    def _on_readable(self) -> None:
        """The pymavlink stream reader (TCP, serial, signed UDP), then the read-done
        callbacks."""
        try:
            self._read_stream()
        finally:
            self._read_done()

    def _read_done(self) -> None:
        """After a reader wake-up handled everything it read (``subscribe_read_done``)."""
        for cb in self._read_done_cbs:
            try:
                cb()
            except Exception as e:
                self.counters.listener_errors += 1
                self.last_error = f"read-done listener: {e!r}"

    def subscribe_read_done(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` in the loop after every reader wake-up, once all messages it
        read are handled: e.g. act on the newest state sample only when several queued."""
        self._read_done_cbs.append(callback)

    def _read_stream(self) -> None:
        f = self._file
        # Every message of this wake-up is stamped with the wake-up time: the moment the
        # datagram was seen at the socket, before pymavlink parses it (state-in latency).
        t_wake = self._clock()
        got = 0
        exhausted = True
        for _ in range(self._max_per_wakeup):
            try:
                msg = f.recv_msg()
            except Exception as e:  # socket trouble: count, never propagate into the loop
                self.counters.recv_errors += 1
                self.last_error = f"recv: {e!r}"
                if isinstance(f, mavutil.mavtcp | mavutil.mavserial):
                    self._link_down()   # a hung-up descriptor stays readable: stop, reopen
                return
            if msg is None:
                exhausted = False
                break
            got += 1
            self._handle(msg, t_wake)
        if exhausted and self._loop is not None and not self._closed:
            # Budget used up: let the loop run its other callbacks (the control cycle), then
            # continue; bytes already inside pymavlink's buffer would not wake the selector.
            self._loop.call_soon(self._on_readable)
            return
        if got == 0 and isinstance(f, mavutil.mavtcp) and self._tcp_at_eof():
            self._link_down()
            return
        if got == 0 and isinstance(f, mavutil.mavtcpin) and f.port is not None \
                and self._tcp_at_eof():
            self._tcpin_client_gone()
            return
        if self._reader_fd is not None and getattr(f, "fd", None) != self._reader_fd:
            self._unregister_reader()  # tcpin accepted / tcp reconnected: new descriptor
            self._register_reader()

    def _tcp_at_eof(self) -> bool:
        port = getattr(self._file, "port", None)
        if port is None:
            return True
        try:
            return port.recv(1, socket.MSG_PEEK) == b""
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True

    def _link_down(self) -> None:
        """The TCP peer went away or the serial device hung up (unplugged, the autopilot
        rebooted): stop reading (such a descriptor is always readable: the loop would spin)
        and reconnect / reopen from a task whose attempts run in a worker thread."""
        self._unregister_reader()
        if self._reconnecting or self._closed:
            return
        self.link_up = False
        self.counters.disconnects += 1
        self._reconnecting = True
        self._tasks.append(asyncio.ensure_future(self._reconnect_loop()))

    def _tcpin_client_gone(self) -> None:
        """``tcpin``: the client closed (EOF; pymavlink returns no data and keeps the dead
        socket, always readable): drop it and listen for the next one."""
        f = self._file
        with contextlib.suppress(Exception):
            f.port.close()
        f.port = None
        f.fd = f.listen.fileno()
        self.counters.disconnects += 1
        self._unregister_reader()
        self._register_reader()

    def _in_daemon_thread(self, fn) -> asyncio.Future:
        """``fn()`` in a daemon thread of its own, awaited as a future. Not the loop's default
        executor: a connect to an unreachable peer blocks there for minutes (the kernel's SYN
        retries), and ``asyncio.run`` waits for that executor's threads before it returns, so
        the daemon's exit would hang behind it; a daemon thread is left behind instead."""
        loop = self._loop
        fut = loop.create_future()

        def settle(ok: bool, value) -> None:
            if not fut.done():
                (fut.set_result if ok else fut.set_exception)(value)

        def target() -> None:
            try:
                result, ok = fn(), True
            except Exception as e:
                result, ok = e, False
            with contextlib.suppress(RuntimeError):       # the loop closed meanwhile
                loop.call_soon_threadsafe(settle, ok, result)

        threading.Thread(target=target, name="mavlink-reconnect", daemon=True).start()
        return fut

    def _reconnect_once(self) -> None:
        """One attempt (in a worker thread); raises when it failed."""
        f = self._file
        if isinstance(f, mavutil.mavserial):
            if not f.reset():        # reopens the device (raises while it is missing)
                raise OSError(f"cannot reopen {f.device}")
            return
        self._tcp_connect_once()

    def _tcp_connect_once(self) -> None:
        f = self._file
        with contextlib.suppress(Exception):
            if f.port is not None:
                f.port.close()
        f.port = None
        f.retries = 1  # one attempt, no sleep inside pymavlink
        f.do_connect()
        f.fd = f.port.fileno()

    async def _reconnect_loop(self) -> None:
        try:
            while not self._closed:
                await asyncio.sleep(self._reconnect_interval_s)
                try:
                    await self._in_daemon_thread(self._reconnect_once)
                except Exception as e:
                    self.last_error = f"reconnect: {e!r}"
                    continue
                if self._closed:      # closed while connecting: close what was just opened
                    with contextlib.suppress(Exception):
                        self._file.close()
                    return
                self.link_up = True
                self.counters.reconnects += 1
                self._register_reader()
                return
        finally:
            self._reconnecting = False

    def _refuse_unsigned(self, mav, msg_id: int) -> bool:
        badsig = mav.signing.badsig_count
        if badsig != self._badsig_seen:
            self._badsig_seen = badsig
            self.counters.bad_signature += 1
        else:
            self.counters.unsigned_refused += 1
        return False

    def _handle(self, msg, t_rx: float) -> None:
        """A pymavlink message (BAD_DATA included): count, decode, :meth:`_accept`."""
        c = self.counters
        c.received += 1
        if msg.get_type() == "BAD_DATA":
            if "signature" not in str(getattr(msg, "reason", "")).lower():
                c.dropped_malformed += 1
            return
        try:
            value = codec.decode(msg)
        except Exception as e:  # DecodeError or a broken field: never into the loop
            c.decode_errors += 1
            self.last_error = f"decode {msg.get_type()}: {e!r}"
            return
        if value is None:
            c.ignored += 1
            return
        self._accept(value, t_rx)

    def _accept(self, value, t_rx: float) -> None:
        """A decoded dataclass: slots, autopilot discovery, ACKs, listeners."""
        c = self.counters
        c.decoded += 1
        cls = type(value)
        key = (cls, value.src_system, value.src_component)
        prev = self._slots_by_src.get(key)
        self._slots_by_src[key] = Slot(value, t_rx, 1 if prev is None else prev.count + 1)
        if cls is codec.Heartbeat and value.is_autopilot:
            self._on_autopilot_heartbeat(value)
        if value.src_component != self.target_component or (
                self.target_system is not None and value.src_system != self.target_system):
            return  # not the autopilot's: only the per-source slot
        if cls is codec.CommandAck and not self._ack_is_ours(value):
            return  # the autopilot's answer to another system (a GCS): not our command's
        prev = self._slots.get(cls)
        self._slots[cls] = Slot(value, t_rx, 1 if prev is None else prev.count + 1)
        if cls is codec.CommandAck:
            self._on_ack(value)
        for cb in self._listeners.get(cls, ()):
            try:
                cb(value, t_rx)
            except Exception as e:
                c.listener_errors += 1
                self.last_error = f"listener: {e!r}"

    def _on_autopilot_heartbeat(self, hb: codec.Heartbeat) -> None:
        if hb.src_component != self.target_component:
            return
        if self.target_system is None:
            self.target_system = hb.src_system
        if hb.src_system != self.target_system:
            return
        first = self.autopilot is None
        self.autopilot = hb
        if first and self.heartbeat_hz > 0 and self.send(codec.encode_heartbeat()):
            self.counters.heartbeats_sent += 1  # udpin: the peer is known only now
        for fut in self._autopilot_waiters:
            if not fut.done():
                fut.set_result(hb)
        self._autopilot_waiters.clear()

    def _ack_is_ours(self, ack: codec.CommandAck) -> bool:
        """Addressed to this system and component (0: not filled in, MAVLink 1 or an
        autopilot that does not set the extension fields)."""
        return (ack.target_system in (0, self.source_system)
                and ack.target_component in (0, self.source_component))

    def _on_ack(self, ack: codec.CommandAck) -> None:
        for q in self._ack_queues.get(ack.command, ()):
            q.put_nowait(ack)

    # ------------------------------------------------------------------ daemon API: state

    def latest(self, cls: type) -> Slot | None:
        """Latest autopilot-originated value of dataclass ``cls`` (e.g. ``codec.Odometry``)."""
        return self._slots.get(cls)

    def latest_from(self, cls: type, src_system: int, src_component: int) -> Slot | None:
        """Latest value of ``cls`` from any given source (e.g. a VO component)."""
        return self._slots_by_src.get((cls, src_system, src_component))

    def age_s(self, cls: type) -> float:
        """Seconds since the latest autopilot ``cls`` arrived (inf if never)."""
        slot = self._slots.get(cls)
        return float("inf") if slot is None else self._clock() - slot.t_rx_s

    def subscribe(self, cls: type, callback: Listener) -> Callable[[], None]:
        """Call ``callback(value, t_rx_s)`` in the loop on each autopilot ``cls``.

        The callback must be quick (set an event, store a reference). Returns an
        unsubscribe function.
        """
        lst = self._listeners.setdefault(cls, [])
        lst.append(callback)

        def unsubscribe() -> None:
            with contextlib.suppress(ValueError):
                lst.remove(callback)

        return unsubscribe

    async def next_message(self, cls: type, timeout_s: float) -> Slot | None:
        """Wait for the next autopilot ``cls``; None on timeout."""
        fut = asyncio.get_running_loop().create_future()

        def cb(value, t_rx):
            if not fut.done():
                fut.set_result(Slot(value, t_rx, 0))

        unsub = self.subscribe(cls, cb)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            return None
        finally:
            unsub()

    async def wait_autopilot(self, timeout_s: float) -> codec.Heartbeat | None:
        """Heartbeat of the autopilot (target system or first found, component 1); None on
        timeout."""
        if self.autopilot is not None:
            return self.autopilot
        fut = asyncio.get_running_loop().create_future()
        self._autopilot_waiters.append(fut)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            return None
        finally:
            with contextlib.suppress(ValueError):
                self._autopilot_waiters.remove(fut)

    # ------------------------------------------------------------------ sending

    def _write(self, buf: bytes) -> bool:
        f = self._file
        port = self._udp_port
        try:
            if port is None:
                f.write(buf)
            elif f.udp_server:
                clients = f.clients
                if not clients:
                    self.counters.send_no_peer += 1
                    return False
                for addr in tuple(clients):
                    port.sendto(buf, addr)
            else:
                port.sendto(buf, self._udp_dest)
        except OSError as e:  # EAGAIN on a full buffer, unreachable, closed socket ...
            self.counters.send_errors += 1
            self.last_error = f"send: {e!r}"
            return False
        self.counters.sent += 1
        return True

    def send(self, msg) -> bool:
        """Pack (sequence, ids, signature) and write one message. Never raises."""
        if self._file is None or self._closed or not self.link_up:
            self.counters.send_no_peer += 1
            return False
        mav = self._file.mav
        try:
            buf = msg.pack(mav)
        except Exception as e:
            self.counters.send_errors += 1
            self.last_error = f"pack: {e!r}"
            return False
        return self._send_packed(mav, buf)

    def _send_packed(self, mav, buf: bytes) -> bool:
        """Advance the sequence and pymavlink's send totals for ``buf``, then write it."""
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return self._write(buf)

    def time_boot_ms(self) -> int:
        """Milliseconds since this connection object was created (our 'boot')."""
        return int((self._clock() - self._t0) * 1000.0)

    def send_attitude_target(self, q_wxyz, thrust_norm: float,
                             type_mask: int = codec.DEFAULT_ATTITUDE_TYPE_MASK) -> bool:
        """Send SET_ATTITUDE_TARGET (attitude ``q_wxyz`` (4,) FRD -> NED, thrust 0..1).

        Non-blocking; never raises. Returns False (and counts) when the values are invalid,
        no autopilot is known yet, or the socket refused the datagram. The frame is the one
        pymavlink would pack for ``codec.encode_set_attitude_target`` (signed when signing).
        """
        c = self.counters
        if self.target_system is None:
            c.send_no_peer += 1
            return False
        f = self._file
        pack = _odometry_native.attitude_target_frame
        if pack is not None and f is not None and not self._closed and self.link_up:
            mav = f.mav
            if not mav.signing.sign_outgoing:
                # the unsigned frame in one call (None: a value the Python below decides)
                buf = pack(q_wxyz, thrust_norm, type_mask, mav.seq, mav.srcSystem,
                           mav.srcComponent, self.time_boot_ms() & 0xFFFFFFFF,
                           self.target_system, self.target_component)
                if buf is not None:
                    return self._send_packed(mav, buf)
        try:
            q, rates, thrust = codec.attitude_target_values(q_wxyz, thrust_norm, type_mask)
        except ValueError as e:
            c.send_rejected += 1
            self.last_error = f"setpoint: {e}"
            return False
        if f is None or self._closed or not self.link_up:
            c.send_no_peer += 1
            return False
        mav = f.mav
        sig = mav.signing
        signed = sig.sign_outgoing
        try:
            buf = frames.set_attitude_target_frame(
                mav.seq, mav.srcSystem, mav.srcComponent, self.time_boot_ms() & 0xFFFFFFFF,
                self.target_system, self.target_component, type_mask, q, rates, thrust,
                (sig.secret_key, sig.link_id, sig.timestamp) if signed else None)
        except Exception as e:
            c.send_errors += 1
            self.last_error = f"pack: {e!r}"
            return False
        if signed:
            sig.timestamp += 1
        return self._send_packed(mav, buf)

    def send_lockstep_tick(self) -> bool:
        """A SET_ATTITUDE_TARGET that sets nothing (attitude, rates and thrust ignored): a
        lockstep simulator advances one step on it, an autopilot ignores it. Sent while the
        companion does not command, so that a lockstep plant's time runs."""
        return self.send_attitude_target(_IDENTITY_Q, 0.0, type_mask=LOCKSTEP_TICK_MASK)

    def send_command_long(self, command: int, params=(), confirmation: int = 0,
                          target_system: int | None = None,
                          target_component: int | None = None) -> bool:
        """Send COMMAND_LONG without waiting. Never raises on I/O."""
        ts = self.target_system if target_system is None else target_system
        if ts is None:
            self.counters.send_no_peer += 1
            return False
        tc = self.target_component if target_component is None else target_component
        try:
            msg = codec.encode_command_long(ts, command, params, tc, confirmation)
        except ValueError as e:
            self.counters.send_rejected += 1
            self.last_error = f"command: {e}"
            return False
        return self.send(msg)

    async def command(self, command: int, params=(), *, timeout_s: float = 1.0,
                      retries: int = 2) -> codec.CommandAck | None:
        """Send COMMAND_LONG and return its final COMMAND_ACK (None when none came).

        Resent up to ``retries`` times (confirmation 0, 1, ...) when no ACK arrives within
        ``timeout_s``; an IN_PROGRESS ACK extends the wait without resending.
        """
        q: asyncio.Queue = asyncio.Queue()
        self._ack_queues.setdefault(command, []).append(q)
        try:
            for attempt in range(retries + 1):
                self.send_command_long(command, params, confirmation=attempt)
                while True:
                    try:
                        ack = await asyncio.wait_for(q.get(), timeout_s)
                    except TimeoutError:
                        break
                    if not ack.in_progress:
                        return ack
            return None
        finally:
            self._ack_queues[command].remove(q)

    async def command_pair(self, cmd: tuple[int, tuple[float, ...]], **kw):
        """:meth:`command` for the ``codec.cmd_*`` (command, params) tuples."""
        return await self.command(cmd[0], cmd[1], **kw)

    async def request_message_interval(self, msg_id: int, rate_hz: float,
                                       timeout_s: float = 1.0) -> codec.CommandAck | None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ``msg_id`` at ``rate_hz`` (<= 0 disables)."""
        return await self.command_pair(codec.cmd_set_message_interval(msg_id, rate_hz),
                                       timeout_s=timeout_s)

    async def read_param(self, name: str, *, timeout_s: float = 1.0,
                         retries: int = 2) -> codec.ParamValue | None:
        """The autopilot's PARAM_VALUE of ``name`` (None when none came).

        PARAM_REQUEST_READ by id is sent up to ``1 + retries`` times, each followed by a wait
        of ``timeout_s`` for a PARAM_VALUE with that ``param_id`` from the autopilot; at most
        ``(1 + retries) * timeout_s`` in all. Decode the value with ``ParamValue.value``
        (the flavour's integer encoding). Never raises on I/O; an invalid name raises
        ValueError before anything is sent.
        """
        codec.encode_param_request_read(0, name)   # an invalid name raises here
        fut = asyncio.get_running_loop().create_future()

        def cb(value: codec.ParamValue, _t_rx: float) -> None:
            if value.param_id == name and not fut.done():
                fut.set_result(value)

        unsub = self.subscribe(codec.ParamValue, cb)
        try:
            for _attempt in range(max(0, int(retries)) + 1):
                if self.target_system is None:
                    self.counters.send_no_peer += 1
                else:
                    self.send(codec.encode_param_request_read(self.target_system, name,
                                                              self.target_component))
                try:
                    return await asyncio.wait_for(asyncio.shield(fut), timeout_s)
                except TimeoutError:
                    continue
            return None
        finally:
            unsub()
            if not fut.done():
                fut.cancel()

    async def read_params(self, names, flavour: str, *, timeout_s: float = 1.0,
                          retries: int = 2) -> dict[str, float | None]:
        """name -> value (decoded for ``flavour``, None when no answer came) of each of
        ``names``, read one after the other with :meth:`read_param`."""
        values: dict[str, float | None] = {}
        for name in names:
            pv = await self.read_param(name, timeout_s=timeout_s, retries=retries)
            values[name] = None if pv is None else pv.value(flavour)
        return values

    async def arm(self, arm: bool = True, force: bool = False, timeout_s: float = 1.0):
        return await self.command_pair(codec.cmd_arm(arm, force), timeout_s=timeout_s)

    def _flavour(self) -> str:
        return self.autopilot.flavour if self.autopilot is not None else "other"

    async def set_offboard_mode(self, timeout_s: float = 1.0) -> codec.CommandAck | None:
        """PX4 OFFBOARD or ArduPilot GUIDED_NOGPS, from the discovered autopilot flavour.

        Stream setpoints for > 1 s before calling this (PX4 refuses OFFBOARD otherwise).
        """
        return await self.command_pair(codec.cmd_offboard(self._flavour()), timeout_s=timeout_s)

    async def land(self, timeout_s: float = 1.0) -> codec.CommandAck | None:
        return await self.command_pair(codec.cmd_land(), timeout_s=timeout_s)

    async def hold(self, timeout_s: float = 1.0, **kw) -> codec.CommandAck | None:
        """Autopilot-side hold (PX4 AUTO.LOITER, ArduPilot ALT_HOLD by default)."""
        return await self.command_pair(codec.cmd_hold(self._flavour(), **kw),
                                       timeout_s=timeout_s)

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.heartbeat_hz
        hb = codec.encode_heartbeat(mavlink.MAV_STATE_ACTIVE)
        next_t = self._clock()
        while True:
            if self.send(hb):
                self.counters.heartbeats_sent += 1
            next_t += period
            delay = next_t - self._clock()
            if delay < 0:  # we fell behind (suspended loop): do not burst to catch up
                next_t = self._clock()
                delay = 0.0
            await asyncio.sleep(delay)
