"""DIR/RESULTS.md text: the compute-time section states how many flights shared the machine
(the --jobs of the invocations that flew), not a fixed "two flights in parallel"."""

from __future__ import annotations

from repc_companion.evaluate.results_md import _compute, campaign_time


def _intro(lines: list[str]) -> str:
    return lines[2]


def test_compute_intro_names_the_jobs_flown():
    history = [{"flown": 59, "wall_s": 2000.0, "jobs": 1, "load_avg_start": [1, 1, 1],
                "load_avg_end": [1, 1, 1]},
               {"flown": 0, "wall_s": 0.0, "jobs": 2}]          # a re-render flies nothing
    jobs = campaign_time(history)["jobs"]
    assert jobs == [1]
    text = _intro(_compute({}, jobs))
    assert "lockstep, 1 flight(s) at a time" in text and "two flights" not in text
    assert "lockstep, 1 or 2 flight(s) at a time" in _intro(_compute({}, [1, 2]))
    assert "as recorded" in _intro(_compute({}, []))


def test_a_bar_in_a_cell_does_not_split_it():
    from repc_companion.evaluate.results_md import _table
    head, sep, row, blank = _table(["claim", "RMS |e|"], [["A2", "mean |y| 0.19 m"]])
    # every line has the header's 2 cells: 3 unescaped bars
    for line in (head, row):
        assert line.replace("\\|", "").count("|") == 3, line
    assert row == "| A2 | mean \\|y\\| 0.19 m |" and sep == "|---|---|" and blank == ""
