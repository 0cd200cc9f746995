"""`repc-companion evaluate`: bad input is one line naming the option (exit 2); the quick
campaign flies and asserts the acceptance ordering."""

from __future__ import annotations

import builtins
import json
import os
import subprocess
import sys

import pytest

from repc_companion.cli import main


@pytest.mark.parametrize("argv,needle", [
    (["--jobs", "0"], "--jobs: expected an integer from 1 to 64, got '0'"),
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
