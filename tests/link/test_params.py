"""PARAM_VALUE / PARAM_REQUEST_READ: codec round trips (PX4 bytewise and ArduPilot cast integer
encodings, the bundled plant's encoder), and MavlinkConnection.read_param (retries, bound)."""

from __future__ import annotations

import asyncio
import math
import struct
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.link.connection import MavlinkConnection

from .peer import FakeAutopilot

INT32, REAL32, UINT8, INT16 = 6, 9, 1, 4


def wire(msg, src=(1, 1)):
    """Pack with a sender of system/component ``src``, parse back, decode."""
    tx = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    rx = mavlink.MAVLink(None)
    return codec.decode(rx.parse_buffer(msg.pack(tx))[0])


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize(("value", "ptype"), [
    (8, INT32), (0, INT32), (-5, INT32), (2**31 - 1, INT32), (200, UINT8), (-300, INT16),
    (0.5, REAL32), (-1.25, REAL32),
])
def test_param_value_round_trip(flavour, value, ptype):
    got = wire(codec.encode_param_value("GUID_OPTIONS", value, ptype, flavour, 7, 3))
    assert isinstance(got, codec.ParamValue)
    assert (got.param_id, got.param_type, got.param_count, got.param_index) == \
        ("GUID_OPTIONS", ptype, 7, 3)
    assert (got.src_system, got.src_component) == (1, 1)
    assert got.value(flavour) == pytest.approx(value, rel=1e-7)
    assert got.is_integer == (ptype != REAL32)


def test_integer_encodings_differ_and_match_the_autopilots():
    px4 = wire(codec.encode_param_value("COM_OBL_RC_ACT", 8, INT32, "px4"))
    ap = wire(codec.encode_param_value("GUID_OPTIONS", 8, INT32, "ardupilot"))
    # PX4: the float field carries the int32's bytes (a denormal); ArduPilot: 8.0.
    assert struct.pack("<f", px4.wire_value) == struct.pack("<i", 8)
    assert ap.wire_value == 8.0
    # Read with the wrong flavour the PX4 value is a tiny float, not 8: the flavour matters.
    assert px4.value("ardupilot") != 8.0 and px4.value("px4") == 8.0


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_the_bundled_plants_encoding_decodes(flavour):
    from repc_sim.params import encode_param_value as plant_encode

    for name, value in (("GUID_OPTIONS", 8.0), ("COM_OBL_RC_ACT", 4.0), ("COM_OF_LOSS_T", 0.7)):
        w, ptype = plant_encode(flavour, name, value)
        msg = mavlink.MAVLink_param_value_message(name.encode(), w, ptype, 3, 0)
        assert wire(msg).value(flavour) == pytest.approx(value)


def _signaling_nan_bits(n: int) -> bool:
    bits = n & 0xFFFFFFFF
    return (bits & 0x7F800000) == 0x7F800000 and (bits & 0x007FFFFF) and not bits & 0x00400000


@given(st.integers(-(2**31), 2**31 - 1), st.sampled_from(["px4", "ardupilot"]))
def test_int32_round_trip_property(n, flavour):
    if flavour == "px4" and _signaling_nan_bits(n):
        # A known limit (codec.param_wire_to_value): these int32 bit patterns are signalling
        # NaNs as float32, quieted when pymavlink widens the field to a Python float.
        return
    w = codec.param_value_to_wire(float(n), INT32, flavour)
    if flavour == "ardupilot" and abs(n) > 2**24:
        # A float32 on the wire holds 24 bits of mantissa: ArduPilot's cast loses the rest.
        w = struct.unpack("<f", struct.pack("<f", w))[0]
        assert codec.param_wire_to_value(w, INT32, flavour) == pytest.approx(n, rel=1e-7)
        return
    w = struct.unpack("<f", struct.pack("<f", w))[0]   # what the wire carries
    assert codec.param_wire_to_value(w, INT32, flavour) == n


def test_param_request_read_round_trip():
    got = wire(codec.encode_param_request_read(1, "COM_OF_LOSS_T"), src=(1, 191))
    assert isinstance(got, codec.ParamRequestRead)
    assert (got.target_system, got.target_component, got.param_id, got.param_index) == \
        (1, 1, "COM_OF_LOSS_T", -1)
    assert (got.src_system, got.src_component) == (1, 191)
    sixteen = "ABCDEFGHIJKLMNOP"                # 16 characters: no terminating NUL on the wire
    assert wire(codec.encode_param_request_read(1, sixteen)).param_id == sixteen


@pytest.mark.parametrize("name", ["", "A" * 17, "GUID\x00", "TÜR", None])
def test_bad_param_names_are_refused(name):
    with pytest.raises(ValueError, match="param_id must be 1-16 ASCII characters"):
        codec.encode_param_request_read(1, name)


def test_signaling_nan_patterns_are_a_known_limit():
    assert _signaling_nan_bits(-4194305) and not _signaling_nan_bits(8)
    assert not _signaling_nan_bits(-1)          # 0xFFFFFFFF: a quiet NaN, kept


def test_bad_values_and_flavours():
    with pytest.raises(ValueError, match="whole number"):
        codec.param_value_to_wire(1.5, INT32, "px4")
    with pytest.raises(ValueError, match="whole number"):
        codec.param_value_to_wire(math.nan, INT32, "ardupilot")
    with pytest.raises(ValueError, match="flavour 'inav'"):
        codec.param_wire_to_value(1.0, INT32, "inav")
    assert math.isnan(codec.param_wire_to_value(math.nan, REAL32, "px4"))
    assert math.isnan(codec.param_wire_to_value(math.nan, INT32, "ardupilot"))


# -- read_param over loopback ---------------------------------------------------------------------
def run(coro, timeout_s=10.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def _linked(peer_kw, fn):
    conn = MavlinkConnection("udpin:127.0.0.1:0", source_system=1)
    peer = None
    try:
        await conn.open()
        peer = FakeAutopilot(**peer_kw).start(conn.local_address)
        assert await conn.wait_autopilot(2.0) is not None
        return await fn(conn, peer)
    finally:
        if peer is not None:
            peer.close()
        await conn.close()


def test_read_param_answer_retry_and_timeout():
    params = {"GUID_OPTIONS": (8, INT32, "ardupilot"), "COM_OF_LOSS_T": (0.5, REAL32, "px4")}

    async def body(conn, peer):
        pv = await conn.read_param("GUID_OPTIONS", timeout_s=0.3, retries=2)
        assert pv is not None and pv.value("ardupilot") == 8.0
        reqs = peer.of_type("PARAM_REQUEST_READ")
        # the first request was ignored by the peer: answered on the retry
        assert [(m.param_id, m.param_index, m.target_component) for m in reqs] == \
            [("GUID_OPTIONS", -1, 1)] * 2
        pv = await conn.read_param("COM_OF_LOSS_T", timeout_s=0.3, retries=0)
        assert pv is not None and pv.value("px4") == pytest.approx(0.5)
        t0 = time.monotonic()
        assert await conn.read_param("NOT_THERE", timeout_s=0.1, retries=2) is None
        elapsed = time.monotonic() - t0
        asked = [m for m in peer.of_type("PARAM_REQUEST_READ") if m.param_id == "NOT_THERE"]
        assert len(asked) == 3 and elapsed < 2.0
        with pytest.raises(ValueError):
            await conn.read_param("A" * 17)

    run(_linked({"params": params, "param_ignore_first": 1}, body))
