"""A2-A4 on synthetic records and pooled numbers: the mission-only laps, the zero-mean and
fan-field criteria and the per-region bound of the fixed-bound experiment (fast, seeded)."""

from __future__ import annotations

import numpy as np
import pytest

from repc_companion.demo.metrics import flight_details, mission_laps
from repc_companion.evaluate import claims

G = 9.80665


def _circle_flight(descent_s: float = 1.0):
    """A 2-lap horizontal circle 5 cm outside the reference, then ``descent_s`` of the
    autopilot's landing (0.7 m/s down) while the daemon still logs lap 1 in mode "landing"."""
    dt, lap_s, r_m = 0.01, 4.0, 1.5
    t = np.arange(0.0, 2 * lap_s, dt)
    th = 2 * np.pi * t / lap_s
    ref = np.c_[r_m * np.cos(th), r_m * np.sin(th), -np.ones_like(t)]
    pos = np.c_[(r_m + 0.05) * np.cos(th), (r_m + 0.05) * np.sin(th), -np.ones_like(t)]
    t_land = t[-1] + dt * np.arange(1, round(descent_s / dt) + 1)
    pos_land = np.tile(pos[-1], (len(t_land), 1))
    pos_land[:, 2] += 0.7 * (t_land - t[-1])
    truth = [{"t_s": float(ti), "pos_ned_m": p.tolist(), "vel_ned_m_s": [0.0, 0.0, 0.0]}
             for ti, p in zip(np.r_[t, t_land], np.r_[pos, pos_land])]
    control = [{"t_s": float(ti), "setpoint_pos_ned_m": rp.tolist(), "lap": int(ti // lap_s),
                "mode": "mission", "status": "ok", "controller_index": 0, "hit": True}
               for ti, rp in zip(t, ref)]
    control += [{"t_s": float(ti), "setpoint_pos_ned_m": ref[-1].tolist(), "lap": 1,
                 "mode": "landing", "status": "ok", "controller_index": 0, "hit": True}
                for ti in t_land]
    return truth, control


def test_mission_laps_leave_the_landing_out_of_the_last_lap():
    truth, control = _circle_flight()
    relabelled = mission_laps(control)
    assert [m["lap"] for m in relabelled if m["mode"] == "landing"] == [-1] * 100
    assert [m["lap"] for m in relabelled if m["mode"] == "mission"] == \
        [m["lap"] for m in control if m["mode"] == "mission"]
    raw = flight_details(truth, control, [2.3] * 3)
    fixed = flight_details(truth, relabelled, [2.3] * 3)
    for lap in fixed["laps"]:                           # the 5 cm radial offset, nothing else
        assert lap["cross_track_rms_m"] == pytest.approx(0.05, abs=2e-3)
        assert lap["cross_track_std_m"][2] == pytest.approx(0.0, abs=1e-9)
    assert raw["laps"][1]["cross_track_rms_m"] > 0.1    # the descent counted as lap 2
    assert fixed["steps"] == raw["steps"]               # violations: the same span


def _group(means_by_flight, stds_by_flight, runs=None):
    """A pooled group with per-flight, per-lap (north, east, down) cross-track numbers."""
    m = np.asarray(means_by_flight, dtype=float)        # (flights, laps)
    s = np.asarray(stds_by_flight, dtype=float)
    three = lambda a: [[[v, 0.0, 0.0] for v in row] for row in a]  # noqa: E731
    return {"runs": runs or len(m), "cross_track_mean_by_flight": three(m),
            "cross_track_std_by_flight": three(s),
            "cross_track_mean_per_lap": [m.mean(0).tolist(), [0.0] * m.shape[1],
                                         [0.0] * m.shape[1]],
            "cross_track_std_per_lap": [s.mean(0).tolist(), [0.0] * m.shape[1],
                                        [0.0] * m.shape[1]]}


ADAPTED_OK = [[0.015, -0.01, 0.012], [-0.005, 0.01, -0.018]]   # last laps within 2 cm
STD = [[0.01] * 3] * 2
UNADAPTED = _group([[0.45, 0.46, 0.47]], [[0.01] * 3])


@pytest.mark.parametrize("lwpr,issgpr,none,expect", [
    (ADAPTED_OK, ADAPTED_OK, UNADAPTED, claims.YES),
    # one ISSGPR flight keeps a 3-cm offset with a 1-cm std: not zero-mean
    (ADAPTED_OK, [[0.01, 0.02, 0.03], [0.0, 0.0, 0.0]], UNADAPTED, claims.NO),
    # within 2 cm but the unadapted offset is only 10 cm: not "far below" it
    (ADAPTED_OK, ADAPTED_OK, _group([[0.1, 0.1, 0.1]], [[0.01] * 3]), claims.NO),
    # the unadapted reference was not flown: no verdict
    (ADAPTED_OK, ADAPTED_OK, None, claims.NOT_RUN),
])
def test_zero_mean_criterion(lwpr, issgpr, none, expect):
    groups = {("crosswind_linear", "epc-lwpr"): _group(lwpr, STD),
              ("crosswind_linear", "epc-issgpr"): _group(issgpr, STD)}
    if none is not None:
        groups[("crosswind_linear", "epc-none")] = none
    out = claims.zero_mean(groups)
    assert out["outcome"] == expect, out
    if none is not None:
        assert "unadapted last-lap |mean|" in out["measured"]


def test_zero_mean_scales_with_the_spread():
    """A wide lap may keep a larger mean: 4 cm at a 10-cm std is within half the spread."""
    wide = _group([[0.04, 0.04, 0.04]], [[0.1] * 3])
    groups = {("crosswind_linear", "epc-lwpr"): wide, ("crosswind_linear", "epc-issgpr"): wide,
              ("crosswind_linear", "epc-none"): UNADAPTED}
    assert claims.zero_mean(groups)["outcome"] == claims.YES


def _fan(rms, violations=(0, 0), maxv=(0.0, 0.0)):
    lap = [[0.0] * len(rms)] * 3
    return {"runs": 2, "cross_track_rms_per_lap": list(rms), "cross_track_mean_per_lap": lap,
            "cross_track_std_per_lap": lap, "violations": list(violations),
            "max_violation": list(maxv)}


@pytest.mark.parametrize("rms,violations,maxv,expect", [
    ((0.10, 0.09, 0.08), (0, 1), (0.0, 0.09), claims.YES),
    ((0.10, 0.09, 0.11), (0, 0), (0.0, 0.0), claims.NO),      # lap 3 worse than lap 1
    ((0.10, 0.09, 0.08), (2, 0), (0.05, 0.0), claims.NO),     # two violation events
    ((0.10, 0.09, 0.08), (1, 0), (0.15, 0.0), claims.NO),     # 0.15 m/s violation
])
def test_fan_criterion(rms, violations, maxv, expect):
    groups = {("fan_wind_circle", "robust-epc"): _fan(rms, violations, maxv),
              ("fan_wind_circle", "robust-epc-none"): _fan((0.2, 0.2, 0.2))}
    out = claims.fan(groups)
    assert out["outcome"] == expect
    assert "robust-epc-none cross-track RMS per lap 0.200 / 0.200 / 0.200 m" in out["measured"]


def _tube_record(alt_m, dvel_max, dvel_stage1, variant="robust-epc"):
    t = np.arange(len(alt_m)) * 0.1
    return {"scenario": "vertical_circle_noise_low", "variant": {"name": variant},
            "status": "ok",
            "series": {"t_s": t.tolist(), "pos_ned_m": [[0.0, 0.0, -a] for a in alt_m],
                       "vel_ned_m_s": [[0.0, 0.0, 0.0]] * len(t),
                       "tube": {"t_s": t.tolist(), "dvel_max": [[d, d / 2, d] for d in dvel_max],
                                "dvel_stage1": [[d, d, d] for d in dvel_stage1]}}}


def test_bound_by_region_splits_at_the_noise_altitude():
    recs = [_tube_record([1.5, 0.8, 0.7, 2.0], [0.09, 0.30, 0.25, 0.10], [0.03, 0.2, 0.1, 0.04]),
            _tube_record([0.9, 1.2], [0.2, 0.12], [0.15, 0.05]),
            _tube_record([0.5], [5.0], [5.0], variant="fixed-bound-x1.00")]   # not Robust EPC
    reg = claims.bound_by_region(recs)
    assert reg == {"noisy": 0.30, "quiet": 0.12, "noisy_stage1": 0.2, "quiet_stage1": 0.05}
    assert claims.bound_by_region([]) == {k: None for k in reg}


def test_fan_lap_without_samples_is_n_a():
    g = _fan((0.10, None, None))
    out = claims.fan({("fan_wind_circle", "robust-epc"): g})
    assert out["outcome"] == claims.NO and "lap 2: RMS n/a m" in out["measured"]


def test_r1_counts_failed_and_incomplete_robust_flights():
    """A scenario whose Robust EPC flights all failed is not dropped from R1's count."""
    from repc_companion.evaluate.aggregate import summarize

    def rec(seed, status):
        return {"scenario": "fan_wind_circle", "seed": seed, "status": status,
                "error": "boom", "variant": {"name": "robust-epc", "controller": "robust-epc"}}

    groups = {("fan_wind_circle", "robust-epc"): summarize(
        {"ok": [], "failed": [rec(0, "failed")], "incomplete": [rec(1, "incomplete")]})}
    acc = [{"id": f"A{i}", "outcome": claims.NOT_RUN} for i in range(1, 7)]
    r1 = claims.paper_claims(groups, acc)[0]
    assert r1["outcome"] == claims.NO
    assert r1["measured"].startswith("0 of 2 Robust EPC flights completed")
    assert r1["missing"] == ["fan_wind_circle/robust-epc seed 0 failed",
                             "fan_wind_circle/robust-epc seed 1 incomplete"]
