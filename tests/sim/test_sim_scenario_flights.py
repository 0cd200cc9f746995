"""Closed loop through the I/O-free World: every bundled scenario is flyable by a plain PD
companion (acceleration -> attitude + thrust with the hover throttle), in OFFBOARD."""

import math

import numpy as np
import pytest
from repc_sim import reference
from repc_sim.position_control import attitude_from_accel
from repc_sim.scenario import bundled_names, load_scenario
from repc_sim.world import World

SETTLE_S = 3.0


def _fly(name: str):
    scn = load_scenario(name)
    w = World(scn, "px4", 0)
    ap = w.autopilot
    hover = w.vehicle.hover_throttle()
    ref = scn.reference
    p0 = np.array(scn.initial.pos_ned_m)
    start = reference.sample(ref, 0.0)[0]
    errs, vmax = [], np.zeros(3)
    for k in range(round((SETTLE_S + reference.duration_s(ref) + 1.0) / w.dt_s)):
        t = w.t_s
        if k == 10:
            assert ap.arm(t, True, False, 0.0) == 0
        if k == 110:
            assert ap.request_mode(t, 6, 0) == 0
        if t < SETTLE_S:  # take off and move to the start of the reference
            s = min(t / 2.5, 1.0)
            pr, vr, ar = start * s + p0 * (1 - s), np.zeros(3), np.zeros(3)
        else:
            pr, vr, ar = reference.sample(ref, t - SETTLE_S)
        acc = ar + 4.0 * (pr - w.estimator.pos_ned_m) + 3.0 * (vr - w.estimator.vel_ned_m_s)
        q, thr = attitude_from_accel(acc, 0.0, hover, math.radians(35))
        ap.on_setpoint(t, 7, q, (0, 0, 0), thr if k > 110 else 0.0)
        w.step()
        if t > SETTLE_S:
            errs.append(float(np.linalg.norm(pr - w.body.pos_ned_m)))
            vmax = np.maximum(vmax, np.abs(w.body.vel_ned_m_s))
    return w, np.sqrt(np.mean(np.square(errs))), vmax


@pytest.mark.slow
@pytest.mark.parametrize("name", bundled_names())
def test_bundled_scenario_is_flyable(name):
    w, rms_err_m, vmax = _fly(name)
    assert not w.body.landed and w.autopilot.mode.name == "OFFBOARD"
    assert rms_err_m < 0.6, rms_err_m
    peak = getattr(w.scenario.reference, "peak_speed_m_s", None)
    if peak is not None:
        assert vmax.max() > 0.8 * peak  # the reference speed is actually reached
