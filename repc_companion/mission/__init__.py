"""Reference trajectories (missions): time-parameterized r(t) = [p_ned (3), v_ned (3)].

Pure numpy: no asyncio, sockets or clocks. Shared conventions (:mod:`.base`): NED metres and
seconds; rest at the start before t = 0 and at the end after ``duration_s``; ``lap_index`` is
-1 before the first lap; constant yaw ``heading_rad``. ``horizon(t0_s, dt_s, n)`` returns
(n, 6) with row k-1 = r(t0_s + k dt_s).

Types: :class:`Hover`; :class:`Leg` (one straight trapezoidal transfer; :func:`takeoff`);
:class:`WaypointLaps` (lap = A -> B -> A); :class:`Circle` (lap = one revolution; horizontal =
north-east plane, vertical = east-down plane facing north); :class:`FigureEight` (horizontal
lemniscate of Gerono, lap = both lobes); :class:`Sequence` (segments back to back;
:func:`with_takeoff`). :func:`mission_from_dict` / :func:`mission_to_dict` map plain dicts.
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
