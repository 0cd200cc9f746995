"""Fresh clone: the README's demo command flies from what is committed (no untracked file,
no state, no config outside the clone).

The clone's own code runs (PYTHONPATH = clone, clone/sim), with this checkout's interpreter and
dependencies; building the clone's virtualenv (`make venv`, a pip install from the index) is
the one part of the README command not repeated here.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import pytest

from ._daemon import REPO


def _readme_demo_args() -> list[str]:
    text = (REPO / "README.md").read_text()
    m = re.search(r"\.venv/bin/repc-companion (demo[^\n#]*)", text)
    assert m, "README.md has no `.venv/bin/repc-companion demo` command"
    return m.group(1).split()


@pytest.mark.slow
def test_readme_demo_command_in_a_fresh_clone(tmp_path):
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", "--depth", "1", f"file://{REPO}", str(clone)],
                   check=True, timeout=120)
    env = dict(os.environ, PYTHONPATH=f"{clone}{os.pathsep}{clone / 'sim'}",
               OPENBLAS_NUM_THREADS="1", HOME=str(tmp_path))
    where = subprocess.run(
        [sys.executable, "-c", "import repc_companion, repc_sim; "
         "print(repc_companion.__file__); print(repc_sim.__file__)"],
        cwd=clone, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(w.startswith(str(clone)) for w in where), where
    r = subprocess.run([sys.executable, "-m", "repc_companion", *_readme_demo_args(), "--json"],
                       cwd=clone, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    print(f"\nfresh clone demo: {json.dumps(s)}")
    assert s["final_state"] == "done"
    assert s["violations"] <= 1 and s["max_violation"] <= 0.1
    assert sorted(p.name for p in clone.iterdir() if p.name == "state") == []   # no litter
