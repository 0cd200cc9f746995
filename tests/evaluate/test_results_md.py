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


def test_campaign_time_counts_interrupted_invocations():
    history = [{"flown": 3, "wall_s": 100.0, "jobs": 2, "load_avg_start": [1, 1, 1],
                "load_avg_end": [2, 2, 2], "interrupted": False},
               {"flown": 0, "wall_s": 40.0, "jobs": 2, "load_avg_start": [1, 1, 1],
                "load_avg_end": [2, 2, 2], "interrupted": True}]
    ct = campaign_time(history)
    assert ct["wall_s"] == 140.0 and ct["invocations"] == 2 and ct["interrupted"] == 1


def test_flights_without_control_samples_or_laps_render(tmp_path):
    """No control samples: no laps, no timings, no steps (freq None): every section says
    n/a instead of raising (KeyError 'mean' in R2, IndexError in A3, freq None)."""
    from repc_companion.evaluate import plan
    from repc_companion.evaluate.aggregate import summarize_all
    from repc_companion.evaluate.claims import all_claims, paper_claims, zero_mean
    from repc_companion.evaluate.figures import write_figures
    from repc_companion.evaluate.results_md import write_results
    from repc_companion.evaluate.runner import load_records, run_plan

    from ._fake import arrange, fake_execute

    specs = plan.build(2, campaign=plan.QUICK)
    arrange(tmp_path, "no_control", *(s.key for s in specs if s.variant.name == "robust-epc"),
            always=True)
    run_plan(specs, tmp_path, jobs=2, progress=False, execute_fn=fake_execute)
    records = load_records(tmp_path)
    robust = [r for r in records if r["variant"]["name"] == "robust-epc"]
    assert robust and all(r["status"] == "ok" and not r["details"]["laps"] for r in robust)
    groups = summarize_all(records)
    claims = all_claims(groups, records, min_seeds=2)
    paper = paper_claims(groups, claims)
    figures = write_figures(records, groups, tmp_path)
    write_results(tmp_path / "RESULTS.md", groups, claims, [], figures, quick=True,
                  specs=specs, paper=paper)
    text = (tmp_path / "RESULTS.md").read_text()
    r2 = next(line for line in text.splitlines() if line.startswith("| R2 |"))
    assert "n/a (no database hit)" in r2 and "**not run**" in r2
    assert "| linear_noise | robust-epc | +v_north | 0 / 0 | n/a |" in text
    r3 = next(line for line in text.splitlines() if line.startswith("| R3 |"))
    assert "intermediate steps per lap none (no laps)" in r3
    no_laps = {"runs": 1, "cross_track_mean_per_lap": [[], [], []],
               "cross_track_std_per_lap": [[], [], []], "cross_track_mean_by_flight": [[]],
               "cross_track_std_by_flight": [[]]}
    a3 = zero_mean({("crosswind_linear", v): no_laps for v in ("epc-none", "epc-lwpr",
                                                                "epc-issgpr")})
    assert a3["outcome"] == "not run" and "epc-lwpr: mean per lap none (no laps)" in \
        a3["measured"]
