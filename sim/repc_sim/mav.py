"""The one place that imports pymavlink (MAVLink 2 is forced before the import)."""

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

mavlink = mavutil.mavlink

__all__ = ["mavlink", "mavutil"]
