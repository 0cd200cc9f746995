"""`repc-companion bench`: the late hit rate is computed from lap 2 on or reported as not
available (never all laps under the lap-2 label); bad options are refused in one line. No
timing is asserted."""

from __future__ import annotations

import json

import pytest

from repc_companion.bench.core import LATE_LAP, hit_rates
from repc_companion.cli import main


def _rows(hits_per_lap: list[list[bool]]) -> list[dict]:
    return [{"lap": lap, "hit": h} for lap, hits in enumerate(hits_per_lap) for h in hits]


def test_the_late_hit_rate_counts_only_the_laps_from_lap_2_on():
    assert LATE_LAP == 2
    r = hit_rates(_rows([[False, False], [False, True], [True, True, True, False]]))
    assert r == {"hit_rate": 0.75, "hit_rate_all": 0.5, "laps": 3}


def test_without_a_lap_2_the_late_hit_rate_is_not_available():
    r = hit_rates(_rows([[False, True], [True, True]]))
    assert r == {"hit_rate": None, "hit_rate_all": 0.75, "laps": 2}


def test_quick_run_reports_no_late_hit_rate_and_honours_the_capacity(capsys):
    """--quick flies 2 laps (0 and 1): no lap 2, so no late hit rate; --capacity is used."""
    assert main(["bench", "--quick", "--case", "quadrotor_linear", "--no-paced", "--json",
                 "--capacity", "7"]) == 0
    [row] = json.loads(capsys.readouterr().out)
    assert row["laps"] == 2 and row["hit_rate"] is None and 0 < row["hit_rate_all"] <= 1
    assert row["capacity"] == 7 and row["db_size"] <= 7


@pytest.mark.parametrize("value", ["0", "-5"])
def test_bench_rejects_a_capacity_below_1_with_exit_code_2(value, capsys):
    assert main(["bench", "--capacity", value]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"repc-companion bench: --capacity must be >= 1, got {value}"
