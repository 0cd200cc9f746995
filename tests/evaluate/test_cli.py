"""`repc-companion evaluate`: bad input is one line naming the option (exit 2); the quick
campaign flies and asserts the acceptance ordering."""

from __future__ import annotations

import builtins
import os
import subprocess
import sys

import pytest

from repc_companion.cli import main


@pytest.mark.parametrize("argv,needle", [
    (["--jobs", "0"], "--jobs: expected an integer from 1 to 64, got '0'"),
    (["--seeds", "many"], "--seeds: expected an integer from 1 to 1000, got 'many'"),
    (["--scenarios", "moon_landing"], "--scenarios: unknown scenario 'moon_landing'"),
])
def test_bad_option_is_one_line(tmp_path, capsys, argv, needle):
    assert main(["evaluate", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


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
