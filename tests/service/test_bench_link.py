"""`repc-companion bench-link` prints every case (no timing asserted; loopback sockets) and
refuses sample counts below 1 in one line."""

from __future__ import annotations

import json

import pytest

from repc_companion.bench.link import main as link_main
from repc_companion.cli import main


def test_bench_link_prints_every_case(capsys):
    assert main(["bench-link", "--samples", "2", "--tight-samples", "3", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    cases = {r["case"] for r in rows}
    for style in ("px4", "plant"):
        assert {f"read cpu ({style})", f"read socket ({style})"} <= cases
    assert {"pack cpu", "send socket"} <= cases
    assert all("paced" in r and "tight" in r for r in rows)


@pytest.mark.parametrize("argv", [["--samples", "0"], ["--samples", "-1"],
                                  ["--tight-samples", "0"]])
def test_bench_link_rejects_sample_counts_below_1_with_exit_code_2(argv, capsys):
    assert main(["bench-link", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"repc-companion bench-link: {argv[0]} must be >= 1, got {argv[1]}"
    assert link_main(argv) == 2        # python -m repc_companion.bench.link
    err = capsys.readouterr().err.strip()
    assert err == f"python -m repc_companion.bench.link: {argv[0]} must be >= 1, got {argv[1]}"
