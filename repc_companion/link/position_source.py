"""The position source's own report of its measurement, for V (DESIGN.md section 2.3), pure.

A VIO or motion-capture bridge on the vehicle's network reports what it measured, and how
well, in one of two ways:

* ODOMETRY (331), as PX4 setups do: position, velocity (NaN when not measured), their
  covariances and a quality;
* VISION_POSITION_ESTIMATE (102) with, when the source measures velocity,
  VISION_SPEED_ESTIMATE (103), as ArduPilot setups (GUIDED_NOGPS with a VIO) do: covariances
  (MAVLink 2 extensions) and no quality.

:class:`PositionSourceReader` picks the freshest report from the source's component
(``link.vo_component_id`` of ``link.vo_system_id``, by default the autopilot's system, at most
``link.vo_max_age_s`` old), ODOMETRY first, and hands it to
:func:`repc_companion.link.measurement_noise.measurement_noise_from_source`: an ODOMETRY as
decoded, the vision pair as a :class:`VisionReport` with the fields that function and the
cycle read. Which message it was is :attr:`PositionSourceReader.message` (events, monitor).

The VISION_* messages are not built on the latency path (``MavlinkConnection.set_eager``:
their Python builders cost tens of microseconds): one in the state sample's datagram is built
right after that cycle, and the next cycle uses it, one period older. V changes on the scale of
the source's noise regions and quality, not of one period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import codec
from .covariance import UNKNOWN_FIRST_NAN, CovarianceInfo

_NAN3 = np.full(3, math.nan)
_NAN3.setflags(write=False)

ODOMETRY = "ODOMETRY"
VISION_POSITION = "VISION_POSITION_ESTIMATE"
VISION_POSITION_SPEED = "VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE"


@dataclass(frozen=True, slots=True)
class VisionReport:
    """A VISION_POSITION_ESTIMATE (+ VISION_SPEED_ESTIMATE) as the source's report, with the
    field names of :class:`~repc_companion.link.codec.Odometry` that V is built from.

    Attributes
    ----------
    time_usec : int
        The position message's ``usec``.
    pos_ned_m : ndarray (3,)
    pose_cov : ndarray (6, 6) or None
        Of (x, y, z, roll, pitch, yaw); ``pose_cov_info`` says how it was read.
    vel_ned_m_s : ndarray (3,)
        The speed message's velocity; NaN without one (the source measures no velocity).
    vel_cov : ndarray (3, 3) or None
    reset_counter : int
        The position message's.
    quality_pct : int
        0: these messages carry no quality (MAVLink's "unknown").
    message : str
        :data:`VISION_POSITION` or :data:`VISION_POSITION_SPEED`.
    """

    time_usec: int
    pos_ned_m: np.ndarray
    pose_cov: np.ndarray | None
    pose_cov_info: CovarianceInfo
    vel_ned_m_s: np.ndarray
    vel_cov: np.ndarray | None
    vel_cov_info: CovarianceInfo
    reset_counter: int
    quality_pct: int
    message: str
    src_system: int = 0
    src_component: int = 0


def vision_report(pos: codec.VisionPositionEstimate,
                  speed: codec.VisionSpeedEstimate | None) -> VisionReport:
    """The source's report from its position message and, when it has one, its speed."""
    if speed is None:
        vel, vel_cov, vel_info, message = _NAN3, None, UNKNOWN_FIRST_NAN, VISION_POSITION
    else:
        vel, vel_cov, vel_info = speed.vel_ned_m_s, speed.vel_cov, speed.vel_cov_info
        message = VISION_POSITION_SPEED
    return VisionReport(pos.usec, pos.pos_ned_m, pos.pose_cov, pos.pose_cov_info, vel, vel_cov,
                        vel_info, pos.reset_counter, 0, message, pos.src_system,
                        pos.src_component)


class PositionSourceReader:
    """The freshest report of the position source (module docstring).

    Parameters
    ----------
    component_id : int
        The source's MAVLink component (0: no source; :meth:`latest` is always None).
    max_age_s : float
        A report older than this (by its arrival) is not used.
    system_id : int or None
        The source's MAVLink system; None: the autopilot's (the link's ``target_system``).
    """

    def __init__(self, component_id: int, max_age_s: float, system_id: int | None = None):
        self.component_id = int(component_id)
        self.max_age_s = float(max_age_s)
        self.system_id = system_id
        self.message = ""            # the message of the last report returned
        self._pair = None            # the (position, speed) slots of the cached report
        self._report: VisionReport | None = None

    def _fresh(self, conn, cls, sysid: int, t_now_s: float):
        slot = conn.latest_from(cls, sysid, self.component_id)
        if slot is None or t_now_s - slot.t_rx_s > self.max_age_s:
            return None
        return slot

    def latest(self, conn, t_now_s: float):
        """The source's freshest report (an ``Odometry`` or a :class:`VisionReport`), or None.

        ``conn``: the link (``latest_from``, ``target_system``); ``t_now_s``: monotonic s, the
        clock of the slots' arrival times.
        """
        sysid = conn.target_system if self.system_id is None else self.system_id
        if not self.component_id or sysid is None:
            return None
        slot = self._fresh(conn, codec.Odometry, sysid, t_now_s)
        if slot is not None:
            self.message = ODOMETRY
            return slot.value
        pos = self._fresh(conn, codec.VisionPositionEstimate, sysid, t_now_s)
        if pos is None:
            return None
        speed = self._fresh(conn, codec.VisionSpeedEstimate, sysid, t_now_s)
        pair = self._pair
        if pair is None or pair[0] is not pos or pair[1] is not speed:   # a new message
            self._pair = (pos, speed)           # one report per pair of slots, not per cycle
            self._report = vision_report(pos.value, None if speed is None else speed.value)
        self.message = self._report.message
        return self._report
