"""Reference trajectories (missions): time-parameterized r(t) = [p_ned (3), v_ned (3)].

Pure numpy: no asyncio, sockets or clocks. See :mod:`repc_companion.mission.base` for the
shared conventions (before/after the mission, laps, yaw).
"""

from repc_companion.mission._validate import SettingError
from repc_companion.mission.base import STATE_DIM, Mission
from repc_companion.mission.circle import Circle
from repc_companion.mission.factory import MISSION_TYPES, mission_from_dict, mission_to_dict
from repc_companion.mission.figure_eight import FigureEight
from repc_companion.mission.hover import Hover
from repc_companion.mission.legs import Leg, WaypointLaps, takeoff
from repc_companion.mission.planar import PLANE_AXES
from repc_companion.mission.sequence import Sequence, with_takeoff

__all__ = [
    "MISSION_TYPES",
    "PLANE_AXES",
    "STATE_DIM",
    "Circle",
    "FigureEight",
    "Hover",
    "Leg",
    "Mission",
    "Sequence",
    "SettingError",
    "WaypointLaps",
    "mission_from_dict",
    "mission_to_dict",
    "takeoff",
    "with_takeoff",
]
