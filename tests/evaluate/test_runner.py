"""Resume logic of the campaign runner: finished records are not redone, failed ones are
retried, fixed-bound flights take their bound from the finished Robust EPC flights."""

from __future__ import annotations

import io

from repc_companion.evaluate import plan
from repc_companion.evaluate.runner import Progress, load_records, read_record, run_plan

from ._fake import fake_execute

SCEN = (plan.Scenario("vertical_circle_noise_low", (
    plan.Entry((plan.ROBUST,), 2), plan.Entry(plan.FIXED[:2], 1))),)


def _calls(out):
    p = out / "calls.txt"
    return p.read_text().split() if p.exists() else []


def test_resume_retries_failed_and_skips_finished(tmp_path):
    specs = plan.build(3, campaign=SCEN)
    assert [s.key for s in specs][-2:] == ["vertical_circle_noise_low/fixed-bound-x1.00/0",
                                            "vertical_circle_noise_low/fixed-bound-x0.75/0"]
    (tmp_path / "fail_once").write_text("1")
    res = run_plan(specs, tmp_path, jobs=2, progress=False, execute_fn=fake_execute)
    assert res["flown"] == 4 and res["failed"] == 1
    failed = read_record(specs[0].record_path(tmp_path).parent / "1.json")
    assert failed["status"] == "failed" and failed["log_tail"][-1] == "boom"
    # fixed bound from the one finished Robust EPC flight (seed 0): scale x elementwise max
    fx = read_record(specs[-2].record_path(tmp_path))
    assert fx["fixed_delta_x"][3] == 0.1 * 1.0
    n_calls = len(_calls(tmp_path))
    res = run_plan(specs, tmp_path, jobs=2, progress=False, execute_fn=fake_execute)
    assert res == {"flown": 1, "failed": 0, "wall_s": res["wall_s"]}
    assert _calls(tmp_path)[n_calls:] == ["vertical_circle_noise_low/robust-epc/1"]
    assert all(r["status"] == "ok" for r in load_records(tmp_path))
    assert run_plan(specs, tmp_path, jobs=2, progress=False,
                    execute_fn=fake_execute)["flown"] == 0


def test_fixed_bound_fails_without_robust_flights(tmp_path):
    (tmp_path / "fail_once").write_text("0 1")
    specs = plan.build(2, campaign=SCEN)
    res = run_plan(specs, tmp_path, jobs=1, progress=False, execute_fn=fake_execute)
    assert res["failed"] == 4
    rec = read_record(specs[-1].record_path(tmp_path))
    assert rec["status"] == "failed" and "no finished robust-epc flight" in rec["error"]


def test_progress_line():
    buf = io.StringIO()
    p = Progress(total=4, skipped=1, jobs=2, stream=buf)
    p.finished({"key": "a/b/0", "status": "ok", "wall_s": 30.0}, running=1)
    lines = buf.getvalue().splitlines()
    assert "1 of 4 flights already finished" in lines[0]
    assert lines[1].startswith("[  2/4] a/b/0") and "~0.5 min left" in lines[1]


def test_campaign_settings_go_to_every_flight_after_its_variant_own():
    sets = ("controller.process_noise_accel_m_s2=1.0", "controller.feedforward=true")
    specs = plan.build(2, sets=sets)
    assert specs and all(s.overrides()[-2:] == list(sets) and s.sets == sets for s in specs)
    assert all(s.overrides()[:-2] == s.variant.overrides() for s in specs)
    assert all(s.sets == () for s in plan.build(2))


def test_plan_caps_and_overrides():
    specs = plan.build(10)
    by = {}
    for s in specs:
        by.setdefault((s.scenario, s.variant.name), []).append(s.seed)
    for v in ("robust-epc", "epc", "rmpc"):
        assert by[("linear_noise", v)] == list(range(10))
    assert by[("fan_wind_circle", "robust-epc")] == [0, 1]
    rmpc = next(s for s in specs if s.variant.name == "rmpc")
    assert "controller.intermediate_horizon=10" in rmpc.variant.overrides()
    robust = next(s for s in specs if s.variant.name == "robust-epc")
    assert "controller.horizon=25" in robust.variant.overrides()
    fan = next(s for s in specs if s.scenario == "fan_wind_circle")
    assert "adaptation.kind=issgpr" in fan.variant.overrides()
    kinds = {s.variant.adaptation for s in specs if s.scenario == "crosswind_linear"
             and s.variant.controller == "epc"}
    assert kinds == {"observer", "lwpr", "issgpr", "none"}
    fan_kinds = {s.variant.adaptation for s in specs if s.scenario == "fan_wind_circle"
                 and s.variant.controller == "robust-epc"}
    assert fan_kinds == {"issgpr", "lwpr", "none"}
    # The reactive baseline is the paper's L1 adaptive control: LQR feedback + the L1 observer.
    reactive = [s for s in specs if s.variant.controller == "reactive"]
    assert reactive and all("adaptation.kind=observer" in s.variant.overrides()
                            for s in reactive)
