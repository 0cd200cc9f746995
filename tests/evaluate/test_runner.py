"""Resume logic of the campaign runner: finished records are not redone, failed and incomplete
ones are flown again, so are records flown with other settings or code; fixed-bound flights
take their bound from every Robust EPC flight, and are flown again when it changes; a worker
that dies, or a parent that dies, takes its flights' processes with it."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from repc_companion.evaluate import plan
from repc_companion.evaluate.aggregate import summarize_all
from repc_companion.evaluate.runner import (
    Progress,
    is_done,
    load_records,
    read_record,
    run_plan,
    why_not_done,
    write_record,
)

from ._fake import arrange, fake_execute

SCEN = (plan.Scenario("vertical_circle_noise_low", (
    plan.Entry((plan.ROBUST,), 2), plan.Entry(plan.FIXED[:2], 1))),)
QUICK = plan.QUICK
ROBUST1 = "vertical_circle_noise_low/robust-epc/1"
FIXED1 = "vertical_circle_noise_low/fixed-bound-x1.00/0"


def _calls(out):
    p = out / "calls.txt"
    return p.read_text().split() if p.exists() else []


def _run(specs, out, jobs=2, **kw):
    return run_plan(specs, out, jobs=jobs, progress=False, execute_fn=fake_execute, **kw)


def _rec(out, key):
    return read_record(Path(out) / "runs" / f"{key}.json")


def _alive(pid: int) -> bool:
    """Running (a zombie is not: here PID 1 does not reap orphans)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] not in "ZX"


def _wait_dead(pids, timeout_s=15.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _pids(out) -> list[int]:
    p = Path(out) / "pids.txt"
    return [int(x) for x in p.read_text().split()] if p.exists() else []


def spawn_flying(code: str, out, *args, **popen) -> tuple[subprocess.Popen, list[int]]:
    """``python -c code *args`` in a session of its own (the fake flights importable), once
    its two workers and their two "daemons" are up (at most 30 s): (process, their PIDs)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen([sys.executable, "-c", code, *args], env=env,
                            start_new_session=True, **popen)
    deadline = time.monotonic() + 30
    while len(_pids(out)) < 4 and time.monotonic() < deadline:
        time.sleep(0.1)
    return proc, _pids(out)


def test_resume_retries_failed_and_skips_finished(tmp_path):
    specs = plan.build(3, campaign=SCEN)
    assert [s.key for s in specs][-2:] == [FIXED1, "vertical_circle_noise_low/fixed-bound-x0.75/0"]
    arrange(tmp_path, "fail", ROBUST1)
    res = _run(specs, tmp_path)
    # Robust EPC seed 1 failed: the fixed-bound flights are not flown with a bound from seed
    # 0 alone (0.10), they wait for it
    assert res["flown"] == 2 and res["failed"] == 3
    failed = _rec(tmp_path, ROBUST1)
    assert failed["status"] == "failed" and failed["log_tail"][-1] == "boom"
    fx = _rec(tmp_path, FIXED1)
    assert fx["status"] == "failed" and "seed 1 (failed) did not finish" in fx["error"]
    assert not any("fixed-bound" in c for c in _calls(tmp_path))
    n_calls = len(_calls(tmp_path))
    res = _run(specs, tmp_path)
    assert res["flown"] == 3 and res["failed"] == 0
    assert _calls(tmp_path)[n_calls] == ROBUST1
    # the bound of every Robust EPC flight: scale x elementwise max (seed 1: 0.11)
    fx = _rec(tmp_path, FIXED1)
    assert fx["fixed_delta_x"][3] == pytest.approx(0.11)
    assert fx["fixed_bound"]["from"] == ["vertical_circle_noise_low/robust-epc/0", ROBUST1]
    assert _rec(tmp_path, "vertical_circle_noise_low/fixed-bound-x0.75/0")["fixed_delta_x"][3] \
        == pytest.approx(0.75 * 0.11)
    assert all(r["status"] == "ok" for r in load_records(tmp_path))
    assert _run(specs, tmp_path)["flown"] == 0


def test_fixed_bound_is_flown_again_when_the_robust_flights_change(tmp_path):
    """A --seeds 1 directory resumed with --seeds 2: the bound now comes from two flights."""
    _run(plan.build(1, campaign=SCEN), tmp_path)
    assert _rec(tmp_path, FIXED1)["fixed_delta_x"][3] == pytest.approx(0.10)
    specs = plan.build(2, campaign=SCEN)
    fixed = next(s for s in specs if s.key == FIXED1)
    assert not is_done(fixed, tmp_path, specs)            # seed 1 not flown yet
    res = _run(specs, tmp_path)
    assert res["flown"] == 3                               # robust seed 1 and both fixed
    assert _rec(tmp_path, FIXED1)["fixed_delta_x"][3] == pytest.approx(0.11)
    assert is_done(fixed, tmp_path, specs)


def test_fixed_bound_kept_when_a_robust_flight_flown_again_gives_the_same_bound(tmp_path):
    specs = plan.build(2, campaign=SCEN)
    _run(specs, tmp_path)
    n_calls = len(_calls(tmp_path))
    (tmp_path / "runs" / "vertical_circle_noise_low" / "robust-epc" / "0.json").unlink()
    res = _run(specs, tmp_path)
    assert res["flown"] == 1 and res["kept"] == 2
    assert _calls(tmp_path)[n_calls:] == ["vertical_circle_noise_low/robust-epc/0"]


def test_fixed_bound_fails_without_robust_flights(tmp_path):
    arrange(tmp_path, "fail", "vertical_circle_noise_low/robust-epc/0", ROBUST1)
    specs = plan.build(2, campaign=SCEN)
    res = _run(specs, tmp_path, jobs=1)
    assert res["failed"] == 4 and res["flown"] == 2
    rec = read_record(specs[-1].record_path(tmp_path))
    assert rec["status"] == "failed" and "seed 0 (failed), seed 1 (failed)" in rec["error"]


def test_an_incomplete_flight_is_recorded_so_flown_again_and_not_pooled(tmp_path):
    specs = plan.build(2, campaign=QUICK)
    key = "linear_noise/epc/1"
    arrange(tmp_path, "incomplete", key)
    res = _run(specs, tmp_path)
    assert res == {**res, "flown": 6, "failed": 0, "incomplete": 1}
    rec = _rec(tmp_path, key)
    assert rec["status"] == "incomplete" and rec["final_state"] == "mission"
    assert "final state mission" in rec["error"] and "details" not in rec
    spec = next(s for s in specs if s.key == key)
    assert why_not_done(spec, specs, tmp_path) == "incomplete"
    g = summarize_all(load_records(tmp_path))[("linear_noise", "epc")]
    assert g["runs"] == 1 and g["seeds"] == [0] and g["incomplete_seeds"] == [1]
    assert g["missing"] == [{"seed": 1, "status": "incomplete", "why": rec["error"]}]
    n_calls = len(_calls(tmp_path))
    assert _run(specs, tmp_path)["flown"] == 1 and _calls(tmp_path)[n_calls:] == [key]
    assert _rec(tmp_path, key)["status"] == "ok"


def test_an_ok_record_of_an_unfinished_flight_from_before_is_incomplete(tmp_path):
    """Records written before the end state was checked: "ok" with 2 of 5 laps flown."""
    specs = plan.build(1, campaign=QUICK)
    _run(specs, tmp_path)
    path = specs[0].record_path(tmp_path)
    rec = read_record(path)
    rec["summary"].update(final_state="mission", stop_reason="")
    write_record(path, rec)
    assert why_not_done(specs[0], specs, tmp_path) == "incomplete"
    assert {r["key"]: r["status"] for r in load_records(tmp_path)}[specs[0].key] == "incomplete"
    assert _run(specs, tmp_path)["flown"] == 1


def test_a_change_of_the_plan_flies_again(tmp_path, monkeypatch):
    specs = plan.build(1, campaign=QUICK)
    _run(specs, tmp_path)
    assert all(is_done(s, tmp_path, specs) for s in specs)
    monkeypatch.setattr(plan, "EPC_HORIZON", 15)
    epc = [s for s in specs if s.variant.controller != "rmpc"]
    assert all(why_not_done(s, specs, tmp_path) == "other settings" for s in epc)
    assert _run(specs, tmp_path)["flown"] == 2             # R-MPC's horizon is another one
    assert "controller.horizon=15" in _rec(tmp_path, epc[0].key)["overrides"]
    assert _run(specs, tmp_path)["flown"] == 0


def test_a_change_of_the_code_flies_again_unless_reused(tmp_path):
    specs = plan.build(1, campaign=QUICK)
    _run(specs, tmp_path, code={"source": "aaaa", "git": None})
    assert _rec(tmp_path, specs[0].key)["code"] == {"source": "aaaa", "git": None}
    new = {"source": "bbbb", "git": None}
    assert why_not_done(specs[0], specs, tmp_path, new) == "other code"
    assert _run(specs, tmp_path, code=new, refly_other_code=False)["flown"] == 0
    assert _run(specs, tmp_path, code=new)["flown"] == 3
    assert _rec(tmp_path, specs[0].key)["code"] == new


def test_a_worker_that_dies_is_recorded_and_takes_its_flight_along(tmp_path):
    specs = plan.build(2, campaign=QUICK)
    key = "linear_noise/epc/0"
    arrange(tmp_path, "die", key)
    res = _run(specs, tmp_path)                       # no BrokenProcessPool escapes
    rec = _rec(tmp_path, key)
    assert rec["status"] == "failed" and "worker process flying it died" in rec["error"]
    assert res["flown"] == 6
    recs = load_records(tmp_path)
    assert len(recs) == 6 and sum(r["status"] == "ok" for r in recs) >= 4   # pool rebuilt
    pids = _pids(tmp_path)
    assert len(pids) == 2 and not _wait_dead(pids, 1.0)   # its "daemon" died with it
    assert _run(specs, tmp_path)["failed"] == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG")
def test_workers_and_their_flights_die_with_the_main_process(tmp_path):
    specs = plan.build(1, campaign=QUICK)
    arrange(tmp_path, "hang", *(s.key for s in specs[:2]))
    code = ("import sys; from repc_companion.evaluate import plan; "
            "from repc_companion.evaluate.runner import run_plan; "
            f"from {fake_execute.__module__} import fake_execute; "
            "run_plan(plan.build(1, campaign=plan.QUICK), sys.argv[1], jobs=2, "
            "progress=False, execute_fn=fake_execute)")
    main, pids = spawn_flying(code, tmp_path, str(tmp_path))
    try:
        assert len(pids) == 4, pids
        main.kill()
        main.wait()
        assert not _wait_dead(pids)
        assert not any((tmp_path / "tmp").iterdir())      # the flights unwound
    finally:
        for pid in _pids(tmp_path):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_progress_line():
    buf = io.StringIO()
    p = Progress(total=4, skipped=1, jobs=2, stream=buf,
                 again={"not flown": 2, "incomplete": 1})
    p.finished({"key": "a/b/0", "status": "ok", "wall_s": 30.0}, running=1)
    lines = buf.getvalue().splitlines()
    assert "1 of 4 flights already finished" in lines[0]
    assert lines[1] == "flown again: 1 incomplete"
    assert lines[2].startswith("[  2/4] a/b/0") and "~0.5 min left" in lines[2]


def test_records_are_written_atomically(tmp_path, monkeypatch):
    path = tmp_path / "a" / "r.json"
    write_record(path, {"x": 1})

    def torn(*_a):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", torn)
    with pytest.raises(OSError):
        write_record(path, {"x": 2})
    assert json.loads(path.read_text()) == {"x": 1}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]     # no temp file left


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
