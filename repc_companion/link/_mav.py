"""The one place that configures and imports pymavlink (MAVLink 2 only).

``MAVLINK20`` must be set before ``pymavlink.mavutil`` is first imported, otherwise mavutil
binds its MAVLink 1 dialect. Every other module of ``link/`` imports ``mavutil`` and the
message definitions (``mavlink``: the v2 ``ardupilotmega`` dialect, a superset of ``common``)
from here. If something imported mavutil earlier without the variable, its dialect is
re-bound to MAVLink 2 here.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported before us without MAVLINK20
    mavutil.set_dialect(mavutil.current_dialect)

__all__ = ["mavlink", "mavutil"]
