"""Test helper: pack a pymavlink message to bytes and parse it back with a second MAVLink."""

from repc_companion.link._mav import mavlink


def through_wire(msg, src_system=1, src_component=1):
    """Encode ``msg`` as MAVLink 2 bytes from (src_system, src_component), parse it back."""
    tx = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    buf = msg.pack(tx)
    assert buf[0] == mavlink.PROTOCOL_MARKER_V2
    rx = mavlink.MAVLink(None)
    out = rx.parse_buffer(buf)
    assert out is not None and len(out) == 1, out
    assert out[0].get_type() != "BAD_DATA", out[0]
    return out[0]
