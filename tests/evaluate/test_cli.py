"""`repc-companion evaluate`: bad input is one line naming the option (exit 2); the campaign
files survive what can happen to them (a torn file, Ctrl-C, other code); the quick campaign
flies and asserts the acceptance ordering."""

from __future__ import annotations

import builtins
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from repc_companion.cli import main
from repc_companion.evaluate import command, provenance, runner

from ._fake import arrange, fake_execute
from .test_runner import _alive, _pids, _wait_dead, spawn_flying

QUICK = ["evaluate", "--quick", "--no-figures"]


@pytest.fixture
def fake(monkeypatch):
    """Flights by the stand-in (tests/evaluate/_fake.py) instead of the SITL."""
    monkeypatch.setattr(runner, "execute", fake_execute)


@pytest.mark.parametrize("argv,needle", [
    (["--jobs", "0"], "--jobs: expected a positive integer, got '0'"),
    (["--seeds", "many"], "--seeds: expected an integer from 1 to 1000, got 'many'"),
    (["--scenarios", "moon_landing"], "--scenarios: unknown scenario 'moon_landing'"),
    (["--set", "controller.alpha"], "--set 'controller.alpha': expected SECTION.KEY="),
    (["--set", "controller.alpha=2"], "--set: controller.alpha"),
    (["--set", "controller.no_such_key=1"], "--set: controller.no_such_key"),
])
def test_bad_option_is_one_line(tmp_path, capsys, argv, needle):
    assert main(["evaluate", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("before,now", [
    (["controller.alpha=0.01"], []), ([], ["controller.alpha=0.01"]),
    (["controller.alpha=0.01"], ["controller.alpha=0.02"]),
])
def test_a_campaign_directory_is_not_resumed_with_other_settings(tmp_path, capsys, before,
                                                                  now):
    (tmp_path / "campaign.json").write_text(json.dumps({"sets": before}))
    argv = [a for x in now for a in ("--set", x)]
    assert main(["evaluate", "--quick", "--no-figures", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert "use another --out" in err and str(before or "nothing") in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "runs").exists()


def test_an_old_campaign_directory_counts_as_flown_without_settings(tmp_path, capsys):
    rec = tmp_path / "runs" / "linear_noise" / "epc" / "0.json"
    rec.parent.mkdir(parents=True)
    rec.write_text("{}")
    assert main(["evaluate", "--quick", "--no-figures", "--out", str(tmp_path),
                 "--set", "controller.alpha=0.01"]) == 2
    assert "holds flights flown with --set nothing" in capsys.readouterr().err


def test_missing_matplotlib_names_the_extra(tmp_path, capsys, monkeypatch):
    real = builtins.__import__

    def no_mpl(name, *a, **k):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mpl)
    assert main(["evaluate", "--quick", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install 'repc-companion[plot]'" in err and len(err.splitlines()) == 1


def test_quick_campaign(tmp_path):
    """linear_noise, Robust EPC vs EPC vs R-MPC over 2 seeds in lockstep SITL (the issue's
    3-minute budget on 2 cores is reported by RESULTS.md, not asserted)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-m", "repc_companion", "evaluate", "--quick",
                        "--jobs", "2", "--out", str(tmp_path)], capture_output=True, text=True,
                       env=env, timeout=1800)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "quick acceptance ordering holds" in p.stdout
    runs = sorted(x.relative_to(tmp_path / "runs").as_posix()
                  for x in (tmp_path / "runs").rglob("*.json"))
    assert runs == [f"linear_noise/{v}/{s}.json" for v in ("epc", "rmpc", "robust-epc")
                    for s in (0, 1)]
    text = (tmp_path / "RESULTS.md").read_text()
    a1 = next(line for line in text.splitlines() if line.startswith("| A1 |"))
    assert a1.endswith("| **reproduces** |"), a1
    assert (tmp_path / "fig12_velocity_linear_noise.png").stat().st_size > 1000
    # resumable: a second invocation flies nothing
    p = subprocess.run([sys.executable, "-m", "repc_companion", "evaluate", "--quick",
                        "--no-figures", "--out", str(tmp_path)], capture_output=True,
                       text=True, env=env, timeout=600)
    assert p.returncode == 0 and "0 flown now" in p.stdout, p.stdout + p.stderr


def test_jobs_are_cut_to_the_cores(tmp_path, capsys, monkeypatch, fake):
    monkeypatch.setattr(command, "usable_cores", lambda: 2)
    assert main([*QUICK, "--jobs", "64", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "--jobs 64 is more than the 2 core(s) this process may use: flying 2 at a " \
           "time" in err
    assert json.loads((tmp_path / "invocations.json").read_text())[-1]["jobs"] == 2


def test_incomplete_flights_are_listed_and_not_pooled(tmp_path, capsys, fake):
    arrange(tmp_path, "incomplete", "linear_noise/robust-epc/1")
    arrange(tmp_path, "fail", "linear_noise/epc/1")
    assert main([*QUICK, "--out", str(tmp_path)]) == 1
    out, err = capsys.readouterr()
    assert "4 of 6 flights finished" in out
    assert "linear_noise/epc/1 (failed), linear_noise/robust-epc/1 (incomplete)" in err
    text = (tmp_path / "RESULTS.md").read_text()
    assert "## Failed and incomplete flights" in text
    assert ("- linear_noise/robust-epc seed 1: incomplete: the mission was not completed "
            "(final state mission, stop reason: none recorded)") in text
    assert "- linear_noise/epc seed 1: failed: the daemon did not finish cleanly" in text
    r1 = next(line for line in text.splitlines() if line.startswith("| R1 |"))
    assert "1 of 2 Robust EPC flights completed" in r1 and "**does not reproduce**" in r1
    a1 = next(line for line in text.splitlines() if line.startswith("| A1 |"))
    assert "1 seeds:" in a1 and "robust-epc seed 1 incomplete, epc seed 1 failed" in a1
    # flown again, pooled once finished
    assert main([*QUICK, "--out", str(tmp_path)]) == 0
    assert "2 flown now" in capsys.readouterr().out
    assert "Failed and incomplete" not in (tmp_path / "RESULTS.md").read_text()


def test_a_torn_invocations_file_is_moved_aside(tmp_path, capsys, fake):
    (tmp_path / "invocations.json").write_text('[{"flown": 6, "wall_')
    assert main([*QUICK, "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "invocations.json was unreadable" in err and "moved to invocations.json." in err
    assert [p.name.startswith("invocations.json.unreadable-")
            for p in tmp_path.glob("invocations.json.*")] == [True]
    history = json.loads((tmp_path / "invocations.json").read_text())
    assert len(history) == 1 and history[0]["flown"] == 6
    assert "6 flights in 1 invocation(s)" in (tmp_path / "RESULTS.md").read_text()


def test_a_torn_campaign_file_is_one_line(tmp_path, capsys):
    (tmp_path / "campaign.json").write_text('{"sets": [')
    assert main([*QUICK, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "campaign.json: unreadable" in err and len(err.splitlines()) == 1


def test_other_code_is_refused_unless_told(tmp_path, capsys, monkeypatch, fake):
    assert main([*QUICK, "--out", str(tmp_path)]) == 0
    old = provenance.code_identity()
    new = {"source": "0123456789abcdef", "git": None}
    monkeypatch.setattr(provenance, "code_identity", lambda: new)
    capsys.readouterr()
    assert main([*QUICK, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"holds 6 finished flight(s) flown with other code (source {old['source']}" in err
    assert "than this (source 0123456789abcdef)" in err
    assert "--code-changed refly flies them again, --code-changed reuse keeps them" in err
    assert main([*QUICK, "--code-changed", "reuse", "--out", str(tmp_path)]) == 0
    assert "0 flown now" in capsys.readouterr().out
    assert main([*QUICK, "--code-changed", "refly", "--out", str(tmp_path)]) == 0
    assert "6 flown now" in capsys.readouterr().out
    assert "Flights flown with source 0123456789abcdef." in (tmp_path / "RESULTS.md").read_text()


def test_ctrl_c_stops_every_flight_in_one_line_and_keeps_the_time(tmp_path, capsys, fake):
    arrange(tmp_path, "hang", "linear_noise/robust-epc/0", "linear_noise/epc/0")
    # Python's own Ctrl-C handler: a test run started in the background of a non-interactive
    # shell (CI) inherits SIGINT ignored, and so would the campaign
    script = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
              "from repc_companion.evaluate import runner; "
              f"from {fake_execute.__module__} import fake_execute; "
              "runner.execute = fake_execute; from repc_companion.cli import main; "
              "sys.exit(main(sys.argv[1:]))")
    p, pids = spawn_flying(script, tmp_path, *QUICK, "--out", str(tmp_path),
                           stderr=subprocess.PIPE, text=True)
    try:
        assert len(pids) == 4
        time.sleep(0.5)
        os.killpg(p.pid, signal.SIGINT)              # a terminal's Ctrl-C: the whole group
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
        for pid in _pids(tmp_path):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines() == [
        "repc-companion evaluate: interrupted: 0 flight(s) finished this time are kept, 2 "
        "stopped unfinished; the same command resumes the campaign"]
    assert not _wait_dead(pids, 1.0)                 # workers and their "daemons"
    assert not any((tmp_path / "tmp").iterdir())     # the flights unwound
    history = json.loads((tmp_path / "invocations.json").read_text())
    assert len(history) == 1 and history[0]["interrupted"] and history[0]["wall_s"] > 0
    assert main([*QUICK, "--out", str(tmp_path)]) == 0
    assert "6 flown now" in capsys.readouterr().out
    assert "in 2 invocation(s) (1 interrupted)" in (tmp_path / "RESULTS.md").read_text()
    assert Path(tmp_path / "invocations.json").exists()
