"""The one place that imports pymavlink. MAVLink 2 is forced before the import; if pymavlink was
already imported in this process with MAVLink 1, the default dialect is reloaded as MAVLink 2.
The default dialect (ardupilotmega, a superset of common with EKF_STATUS_REPORT) is used, and
never switched, so an in-process companion's pymavlink state is left alone."""

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":
    mavutil.set_dialect(mavutil.current_dialect)

mavlink = mavutil.mavlink

__all__ = ["mavlink", "mavutil"]
