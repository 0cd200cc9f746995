"""`python -m repc_companion.bench.link`: the MAVLink edge's share of state -> setpoint.

Cases, each timed paced (sleep to the next 10 ms deadline before every sample, as the 100 Hz
loop does: work right after a sleep runs several times slower here) and in a tight loop:

* ``read cpu``: one PX4-like state datagram (ATTITUDE_QUATERNION + LOCAL_POSITION_NED +
  ODOMETRY) to codec dataclasses: pymavlink ``parse_buffer`` + ``codec.decode`` against
  ``frames.split_frames`` + ``frames.decode_frame`` (with the ODOMETRY builder ``auto`` picks,
  the compiled one of ``link.odometry_native`` when built, and with the Python builder);
* ``read socket``: the same datagram waiting in a loopback socket, until a
  ``MavlinkConnection`` calls its ODOMETRY listener (the daemon's "read" part: its cycle runs
  in that listener; the reader callback is run once): pymavlink's reader
  (``udp_fast_path=False``) against the fast path;
* ``pack cpu``: one SET_ATTITUDE_TARGET: ``codec.encode_set_attitude_target`` + pymavlink's
  ``msg.pack`` against ``frames.set_attitude_target_frame``;
* ``send socket``: ``MavlinkConnection.send(encode_set_attitude_target(...))`` (pymavlink pack)
  against ``send_attitude_target`` (checks, pack, sendto to the udpin peer).

``--style`` picks the ODOMETRY: ``px4`` (BODY_FRD velocity, diagonal-only covariances) or
``plant`` (the bundled plant's: LOCAL_NED velocity, position block with cross terms).
Figures in microseconds (p50 / p99).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import sys
import time

import numpy as np

from repc_companion.bench.pacing import time_calls
from repc_companion.link import bench_workloads as wl
from repc_companion.link import codec, odometry_native
from repc_companion.link.connection import MavlinkConnection

_Q = (0.9961946980917455, 0.0, 0.0, 0.08715574274765817)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--samples", type=int, default=300,
                        help="paced samples per case (>= 1)")
    parser.add_argument("--tight-samples", type=int, default=2000,
                        help="tight-loop samples per case (>= 1)")
    parser.add_argument("--style", choices=(*wl.ODOMETRY_STYLES, "both"), default="both")
    parser.add_argument("--no-socket", action="store_true", help="CPU cases only")
    parser.add_argument("--no-paced", action="store_true", help="tight loop only")
    parser.add_argument("--json", action="store_true", help="print a JSON list")


def _row(case: str, variant: str, args, fn, before=None, after=None) -> dict:
    row = {"case": case, "variant": variant}
    runs = [("tight", False, args.tight_samples)]
    if not args.no_paced:
        runs.insert(0, ("paced", True, args.samples))
    for name, paced, n in runs:
        us = time_calls(fn, n, paced, before, after)
        row[name] = {"p50": round(float(np.percentile(us, 50)), 1),
                     "p99": round(float(np.percentile(us, 99)), 1)}
    return row


def cpu_rows(args, style: str) -> list[dict]:
    datagram = wl.state_datagram(style)
    rx = wl.pymavlink_parser()
    ref, fast = wl.read_pymavlink(rx, datagram), wl.read_frames(datagram)
    assert [type(v) for v in ref] == [type(v) for v in fast], (ref, fast)
    mav_a, mav_b = wl.setpoint_sender(), wl.setpoint_sender()
    assert wl.pack_pymavlink(mav_a, _Q, 0.5, 1234) == wl.pack_frames(mav_b, _Q, 0.5, 1234)
    rows = [
        _row(f"read cpu ({style})", "pymavlink parse + codec.decode", args,
             lambda: wl.read_pymavlink(rx, datagram)),
        _row(f"read cpu ({style})", f"frames (ODOMETRY {odometry_native.select()})", args,
             lambda: wl.read_frames(datagram)),
    ]
    if odometry_native.fast is not None:  # the Python builder next to the compiled one
        odometry_native.select("python")
        try:
            slow = wl.read_frames(datagram)
            assert [type(v) for v in slow] == [type(v) for v in fast]
            rows.append(_row(f"read cpu ({style})", "frames (ODOMETRY python)", args,
                             lambda: wl.read_frames(datagram)))
        finally:
            odometry_native.select()
    return rows


def pack_rows(args) -> list[dict]:
    mav = wl.setpoint_sender()
    t = [0]

    def old():
        t[0] += 10
        wl.pack_pymavlink(mav, _Q, 0.5, t[0])

    def new():
        t[0] += 10
        wl.pack_frames(mav, _Q, 0.5, t[0])

    return [_row("pack cpu", "encode + pymavlink pack", args, old),
            _row("pack cpu", "frames", args, new)]


def _drain(sock: socket.socket) -> None:
    while True:
        try:
            sock.recv(65535)
        except BlockingIOError:
            return


async def socket_rows(args, styles) -> list[dict]:
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    conns = {}
    hearing: dict[bool, list[float]] = {}  # perf_counter when the ODOMETRY listener ran
    rows = []
    try:
        for fast in (False, True):
            conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1, heartbeat_hz=0,
                                     target_system=1, udp_fast_path=fast)
            conns[fast] = conn
            await conn.open()
            heard: list[float] = []
            hearing[fast] = heard
            conn.subscribe(codec.Odometry, lambda _v, _t, heard=heard:
                           heard.append(time.perf_counter()))
        for style in styles:
            datagram = wl.state_datagram(style)
            for fast, conn in conns.items():
                addr = conn.local_address
                count0 = [0]
                heard = hearing[fast]

                def send(conn=conn, addr=addr, datagram=datagram, count0=count0):
                    peer.sendto(datagram, addr)
                    slot = conn.latest(codec.Odometry)
                    count0[0] = 0 if slot is None else slot.count

                def check(conn=conn, count0=count0):
                    slot = conn.latest(codec.Odometry)
                    if slot is None or slot.count != count0[0] + 1:
                        raise RuntimeError("the datagram was not read in one reader call")

                def read(conn=conn, heard=heard):
                    heard.clear()
                    conn.read_now()
                    return heard[0]

                rows.append(_row(f"read socket ({style})",
                                 "fast path" if fast else "pymavlink reader", args,
                                 read, before=send, after=check))
        for fast, conn in conns.items():
            if fast:
                def sp(conn=conn):
                    conn.send_attitude_target(_Q, 0.5, 7)
            else:
                def sp(conn=conn):
                    conn.send(codec.encode_set_attitude_target(
                        _Q, 0.5, conn.target_system, conn.target_component, 7,
                        conn.time_boot_ms()))
            sent0 = conn.counters.sent
            rows.append(_row("send socket", "send_attitude_target" if fast
                             else "send(encode_set_attitude_target)", args, sp,
                             after=lambda peer=peer: _drain(peer)))
            if conn.counters.sent == sent0:
                raise RuntimeError("no setpoint was sent")
    finally:
        for conn in conns.values():
            await conn.close()
        peer.close()
    return rows


def _print(rows: list[dict]) -> None:
    print(f"{'case':24s} {'variant':34s} {'paced p50':>10s} {'p99':>8s} "
          f"{'tight p50':>10s} {'p99':>8s}   [us]")
    for r in rows:
        paced = r.get("paced", {"p50": float("nan"), "p99": float("nan")})
        print(f"{r['case']:24s} {r['variant']:34s} {paced['p50']:10.1f} {paced['p99']:8.1f} "
              f"{r['tight']['p50']:10.1f} {r['tight']['p99']:8.1f}")


def _validate(args) -> None:
    from repc_companion.cli import UserError

    for flag, value in (("--samples", args.samples), ("--tight-samples", args.tight_samples)):
        if value < 1:
            raise UserError(f"{flag} must be >= 1, got {value}")


def run(args) -> int:
    _validate(args)
    styles = wl.ODOMETRY_STYLES if args.style == "both" else (args.style,)
    rows = []
    for style in styles:
        rows += cpu_rows(args, style)
    rows += pack_rows(args)
    if not args.no_socket:
        rows += asyncio.run(socket_rows(args, styles))
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        _print(rows)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m repc_companion.bench.link",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    from repc_companion.cli import UserError

    try:
        return run(parser.parse_args(argv))
    except UserError as exc:
        print(f"{parser.prog}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
