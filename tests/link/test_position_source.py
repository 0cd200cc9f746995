"""The position source's report for V: ODOMETRY first, else VISION_POSITION_ESTIMATE (+
VISION_SPEED_ESTIMATE), fresh only, from the source's component of the autopilot's system; V
from the vision pair (link.position_source, link.measurement_noise)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.link.connection import Slot
from repc_companion.link.measurement_noise import NoiseMapping, measurement_noise_from_source
from repc_companion.link.position_source import (
    ODOMETRY,
    VISION_POSITION,
    VISION_POSITION_SPEED,
    PositionSourceReader,
    VisionReport,
    vision_report,
)

M = NoiseMapping(0.002, 0.5, 0.02, 1.0)
NAN = math.nan
VO = 197


def _tri6(diag):
    m = np.diag(diag)
    return [m[i, j] for i in range(6) for j in range(i, 6)]


def _pos(usec=5, var=(9e-4, 9e-4, 4e-4), sysid=1, comp=VO):
    cov = [NAN] * 21 if var is None else _tri6([*var, 1e-3, 1e-3, 1e-3])
    return codec.vision_position_from_fields(usec, (1.0, 2.0, -1.5), (0.0, 0.0, 0.3), cov, 2,
                                             sysid, comp)


def _speed(usec=5, var=(0.01, 0.04, 0.0025), comp=VO):
    rows = [NAN] * 9 if var is None else np.diag(var).ravel().tolist()
    return codec.vision_speed_from_fields(usec, (0.5, -0.25, 0.0), rows, 2, 1, comp)


def _odom(comp=VO):
    return codec.odometry_from_fields(
        7, 1, 1, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0), (NAN,) * 3, (NAN,) * 3,
        _tri6([1e-4] * 6), [NAN] * 21, 0, mavlink.MAV_ESTIMATOR_TYPE_MOCAP, 100, 1, comp)


class FakeLink:
    """``latest_from`` and ``target_system`` of a MavlinkConnection: slots by (class,
    system, component) with their arrival times."""

    def __init__(self, target_system=1):
        self.target_system = target_system
        self.slots = {}

    def put(self, value, t_rx_s):
        key = (type(value), value.src_system, value.src_component)
        self.slots[key] = Slot(value, t_rx_s, 1)

    def latest_from(self, cls, sysid, comp):
        return self.slots.get((cls, sysid, comp))


def test_vision_pair_is_the_report_and_its_covariances_are_v():
    link, reader = FakeLink(), PositionSourceReader(VO, 0.2)
    link.put(_pos(), 10.0)
    link.put(_speed(), 10.0)
    rep = reader.latest(link, 10.05)
    assert isinstance(rep, VisionReport) and reader.message == VISION_POSITION_SPEED
    assert rep.quality_pct == 0 and rep.reset_counter == 2 and rep.time_usec == 5
    r = measurement_noise_from_source(rep, M)
    assert (r.pos_source, r.vel_source) == ("vo-covariance", "vo-covariance")
    np.testing.assert_allclose(np.diag(r.V), [9e-4, 9e-4, 4e-4, 0.01, 0.04, 0.0025],
                               rtol=1e-6)
    assert reader.latest(link, 10.06) is rep        # the same pair: the same report


def test_position_only_source_has_an_unmeasured_velocity():
    link, reader = FakeLink(), PositionSourceReader(VO, 0.2)
    link.put(_pos(), 10.0)
    rep = reader.latest(link, 10.0)
    assert reader.message == VISION_POSITION and np.isnan(rep.vel_ned_m_s).all()
    r = measurement_noise_from_source(rep, M)
    assert (r.pos_source, r.vel_source) == ("vo-covariance", "unmeasured")
    np.testing.assert_allclose(np.diag(r.V)[3:], [1.0] * 3)


def test_a_stale_speed_is_not_paired_and_a_stale_position_is_no_report():
    link, reader = FakeLink(), PositionSourceReader(VO, 0.2)
    link.put(_speed(), 9.0)
    link.put(_pos(), 10.0)
    assert reader.latest(link, 10.1).message == VISION_POSITION
    link.put(_speed(), 10.15)
    assert reader.latest(link, 10.15).message == VISION_POSITION_SPEED   # a new pair
    assert reader.latest(link, 10.25) is None                           # position 0.25 s old


def test_odometry_comes_first_and_other_components_or_systems_are_not_the_source():
    link, reader = FakeLink(), PositionSourceReader(VO, 0.2)
    link.put(_pos(), 10.0)
    link.put(_odom(), 10.0)
    assert isinstance(reader.latest(link, 10.0), codec.Odometry)
    assert reader.message == ODOMETRY
    other = FakeLink()
    other.put(_pos(comp=191), 10.0)
    other.put(_pos(sysid=2), 10.0)
    assert reader.latest(other, 10.0) is None
    assert PositionSourceReader(0, 0.2).latest(link, 10.0) is None        # no source
    assert reader.latest(FakeLink(target_system=None), 10.0) is None      # no autopilot yet
    # a bridge with a system id of its own (link.vo_system_id)
    assert PositionSourceReader(VO, 0.2, system_id=2).latest(other, 10.0).message == \
        VISION_POSITION
    assert PositionSourceReader(VO, 0.2, system_id=2).latest(
        FakeLink(target_system=None), 10.0) is None


@pytest.mark.parametrize("pos_var, speed_var", [
    (None, (0.01,) * 3),            # no position covariance, and these messages have no quality
    ((0.0,) * 3, (0.01,) * 3),      # zeros: a sender without the MAVLink 2 extension
    ((9e-4,) * 3, (0.0,) * 3),      # the same for the speed
    ((9e-4,) * 3, None),            # the speed is measured, its noise unknown
])
def test_vision_reports_that_say_nothing_usable_fall_back(pos_var, speed_var):
    rep = vision_report(_pos(var=pos_var), _speed(var=speed_var))
    assert measurement_noise_from_source(rep, M) is None


def test_a_partly_zero_diagonal_is_floored_not_discarded():
    rep = vision_report(_pos(var=(0.0, 0.0, 1e-6)), None)
    r = measurement_noise_from_source(rep, M)
    assert r.pos_source == "vo-covariance"
    np.testing.assert_allclose(np.diag(r.V)[:3], [0.002 ** 2] * 3)
