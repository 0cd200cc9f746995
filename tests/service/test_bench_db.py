"""`repc-companion bench-db` prints every case per table size (no timing asserted) and refuses
bad options in one line."""

from __future__ import annotations

import pytest

from repc_companion.bench.database import table
from repc_companion.cli import main


def test_bench_db_prints_every_case_per_size(capsys):
    assert main(["bench-db", "--sizes", "3,40", "--samples", "2", "--tight-samples", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for size in (3, 40):
        cases = [ln.split(None, 1)[1] for ln in lines if ln.split()[0] == str(size)]
        assert [c.split("  ")[0] for c in cases] == [
            "db messages", "snapshot", "to_dict", "save encode: one json.dumps",
            "save encode: longest chunk (32)"]


def test_the_benchmark_table_is_full_and_distinct():
    db = table(50, 12, seed=1)
    assert len(db) == 50 and len({e.active for e in db.entries()}) == 50
    assert all(len(e.active) == 12 for e in db.entries())


@pytest.mark.parametrize("argv", [["--sizes", "a,b"], ["--sizes", "0"], ["--samples", "0"],
                                  ["--active-rows", "301"]])
def test_bench_db_rejects_bad_options_with_exit_code_2(argv, capsys):
    assert main(["bench-db", *argv]) == 2
    assert "bench-db:" in capsys.readouterr().err
