"""`repc-companion bench-adaptation` runs and prints one block per learner (no timing asserted)."""

from __future__ import annotations

import pytest

from repc_companion.cli import main


def test_bench_prints_every_learner(capsys):
    rc = main(["bench-adaptation", "--learners", "observer,lwpr,issgpr", "--paced-steps", "5",
               "--tight-steps", "20", "--warmup-samples", "200", "--growth-samples", "100",
               "--growth-blocks", "2", "--period-ms", "1", "--n-frequencies", "20"])
    out = capsys.readouterr().out
    assert rc == 0
    for name in ("observer", "lwpr", "issgpr"):
        assert any(line.startswith(name) and "paced p50" in line for line in out.splitlines())
    assert out.count("growth: tight p50") == 3


@pytest.mark.parametrize("argv", [["--learners", "kalman"], ["--tight-steps", "0"],
                                  ["--period-ms", "-1"]])
def test_bench_rejects_bad_options_with_exit_code_2(argv, capsys):
    assert main(["bench-adaptation", *argv]) == 2
    assert "bench-adaptation:" in capsys.readouterr().err
