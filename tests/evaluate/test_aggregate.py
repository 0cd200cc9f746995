"""Campaign metrics and aggregation: binomial intervals, cross-track geometry, per-row and
per-lap counts, the acceptance checks on synthetic pooled numbers (fast, seeded)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from repc_companion.demo.metrics import (
    constraint_row_steps,
    cross_track,
    flight_details,
    flight_metrics,
)
from repc_companion.evaluate import claims
from repc_companion.evaluate.aggregate import clopper_pearson, row_frequencies, wilson


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (5, 6000), (0, 6000)])
def test_intervals_match_scipy(k, n):
    ref = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    assert clopper_pearson(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    ref = stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
    assert wilson(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)


def test_clopper_pearson_covers():
    rng = np.random.default_rng(7)
    p, n = 0.002, 3000
    ks = rng.binomial(n, p, size=2000)
    cover = np.mean([lo <= p <= hi for lo, hi in (clopper_pearson(int(k), n) for k in ks)])
    assert cover >= 0.95


def test_cross_track_line_and_circle():
    y = np.linspace(-1.8, 1.8, 50)
    path = np.c_[np.zeros_like(y), y, -np.ones_like(y)]
    path = np.r_[path, path[::-1]]                    # back and forth, with a repeated point
    pos = np.array([[0.2, 0.33, -1.1], [-0.1, 1.9, -1.0]])
    e = cross_track(pos, path)
    assert e[0] == pytest.approx([0.2, 0.0, -0.1], abs=1e-12)
    assert e[1] == pytest.approx([-0.1, 0.1, 0.0], abs=1e-12)   # beyond the end point
    th = np.linspace(0, 2 * np.pi, 2000)
    circle = np.c_[1.5 * np.cos(th), 1.5 * np.sin(th), np.zeros_like(th)]
    q = np.array([[1.7 * np.cos(0.3), 1.7 * np.sin(0.3), 0.05]])
    e = cross_track(q, circle)[0]
    assert e == pytest.approx([0.2 * np.cos(0.3), 0.2 * np.sin(0.3), 0.05], abs=1e-4)


def test_constraint_rows():
    vel = np.array([[2.1, 0, 0], [0, -2.5, 0], [0, 0, 1.2], [0, 0, -1.01], [1.9, 1.9, 0]])
    assert constraint_row_steps(vel, np.array([2.0, 2.0, 1.0])) == [1, 0, 0, 1, 1, 1]


def _flight(seed=0, laps=3, vio_lap=1):
    """Truth and control of a synthetic back-and-forth flight (100 Hz)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, laps * 2.0, 0.01)
    lap = (t // 2.0).astype(int)
    ref_y = 1.2 * np.sin(np.pi * t / 2.0)
    vy = 0.6 * np.pi * np.cos(np.pi * t / 2.0)            # peak 1.88 m/s
    vy = np.where((lap == vio_lap) & (np.abs(t - (vio_lap * 2 + 0.0)) < 0.05), 2.3, vy)
    truth = [{"t_s": float(ti), "pos_ned_m": [0.05 + 0.01 * rng.standard_normal(), y, -1.0],
              "vel_ned_m_s": [0.0, v, 0.0]} for ti, y, v in zip(t, ref_y, vy)]
    control = [{"t_s": float(ti), "setpoint_pos_ned_m": [0.0, y, -1.0], "lap": int(k),
                "status": "intermediate" if (k == 0 and i % 10 == 0) else "ok",
                "controller_index": -1 if (k == 0 and i % 10 == 0) else int(k), "hit": True,
                "query_us": 50.0 + k, "cycle_us": 900.0}
               for i, (ti, y, k) in enumerate(zip(t, ref_y, lap))]
    return truth, control


def test_flight_details_per_lap_and_rows():
    truth, control = _flight()
    d = flight_details(truth, control, [2.0, 2.0, 1.0], with_series=True)
    base = flight_metrics(truth, control, [2.0, 2.0, 1.0])
    assert sum(d["row_violating_steps"]) == base["violating_steps"] > 0
    assert d["row_violating_steps"][2] == base["violating_steps"]          # +v_east only
    assert [lap["lap"] for lap in d["laps"]] == [0, 1, 2]
    assert d["laps"][0]["intermediate_steps"] == base["intermediate_steps_per_lap"][0] == 20
    assert d["laps"][1]["violating_steps"] == base["violating_steps"]
    for lap in d["laps"]:
        assert lap["cross_track_mean_m"][0] == pytest.approx(0.05, abs=0.005)
        assert lap["cross_track_std_m"][0] == pytest.approx(0.01, abs=0.003)
    assert d["query_us"]["hit"]["p50"] == 51.0
    assert d["controllers_used"] == 3
    assert len(d["series"]["t_s"]) == len(d["series"]["vel_ned_m_s"]) == d["steps"]


def test_row_frequencies_pool_over_flights():
    recs = [{"details": {"rows": ["a", "b"], "steps": 1000, "row_violating_steps": [k, 0]}}
            for k in (0, 3)]
    rows = row_frequencies(recs, alpha=0.001)
    assert rows[0]["k"] == 3 and rows[0]["n"] == 2000 and rows[0]["freq"] == 0.0015
    assert rows[0]["consistent"] and rows[1]["consistent"]
    assert row_frequencies(recs, alpha=None)[0]["consistent"] is None


def _g(steps, maxv, runs=10):
    return {"runs": runs, "violating_steps": steps, "max_violation": maxv,
            "violations": [int(s > 0) for s in steps]}


@pytest.mark.parametrize("robust,epc,rmpc,maxv,expect", [
    ([0] * 10, [3] * 10, [5] * 10, 0.0, claims.YES),
    ([1] * 10, [5] * 10, [5] * 10, 0.05, claims.YES),          # exactly 5x fewer
    ([1] * 10, [4] * 10, [9] * 10, 0.05, claims.NO),           # EPC only 4x
    ([0] * 10, [0] * 10, [5] * 10, 0.0, claims.NO),            # EPC never violated
    ([0] * 10, [3] * 10, [5] * 10, 0.2, claims.NO),            # Robust EPC violated by 0.2
])
def test_ordering(robust, epc, rmpc, maxv, expect):
    groups = {("linear_noise", "robust-epc"): _g(robust, [maxv] * 10),
              ("linear_noise", "epc"): _g(epc, [0.1] * 10),
              ("linear_noise", "rmpc"): _g(rmpc, [0.3] * 10)}
    assert claims.ordering(groups)["outcome"] == expect


def test_ordering_needs_enough_seeds():
    groups = {(sc, v): _g([0] * 3 if v == "robust-epc" else [4] * 3, [0.0] * 3, runs=3)
              for sc, v in [("linear_noise", "robust-epc"), ("linear_noise", "epc"),
                            ("linear_noise", "rmpc")]}
    assert claims.ordering(groups)["outcome"] == claims.NO
    assert claims.ordering(groups, min_seeds=3)["outcome"] == claims.YES
    assert claims.ordering({})["outcome"] == claims.NOT_RUN


def test_fit_bound_slopes():
    rng = np.random.default_rng(3)
    speed, alt = rng.uniform(0, 1.5, 500), rng.uniform(1, 3, 500)
    bound = 0.05 + 0.02 * speed + 0.01 * alt + 0.001 * rng.standard_normal(500)
    fit = claims.fit_bound(np.c_[bound, speed, alt], stats)
    assert fit["slope_per_speed_s"] == pytest.approx(0.02, abs=1e-3)
    assert fit["slope_per_altitude_1_s"] == pytest.approx(0.01, abs=1e-3)
