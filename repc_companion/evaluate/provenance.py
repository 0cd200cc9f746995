"""Which code a flight was flown with, stored in its record.

The identity is a hash of the source files that decide a flight: the daemon and the demo
(``repc_companion/``, except ``evaluate/``, which only schedules flights and pools their
records) and the plant (``repc_sim/``, with its scenario files): ``*.py``, ``*.c``, ``*.h``
and ``*.yaml``, by relative path and content. Not the git commit alone: a campaign is often
flown from a tree with uncommitted edits, which the commit does not see. The commit (``git
describe --dirty``) is kept beside the hash for people, when the package is a git checkout.
About 160 files, a few milliseconds; the same tree always gives the same hash.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import subprocess
from pathlib import Path

SOURCE_SUFFIXES = (".py", ".c", ".h", ".yaml")
#: Directories of repc_companion/ left out of the identity (flights do not run their code).
NOT_FLIGHT_CODE = ("evaluate",)


def _package_dir(name: str) -> Path | None:
    spec = importlib.util.find_spec(name)          # top-level: finds without importing
    return Path(spec.origin).parent if spec is not None and spec.origin else None


def source_hash(roots: list[Path], skip: tuple[str, ...] = ()) -> str:
    """SHA-256 (hex, first 16 digits) over the source files under ``roots``, in path order;
    ``skip``: top-level directories of a root left out."""
    h = hashlib.sha256()
    for root in roots:
        files = sorted(p for p in root.rglob("*") if p.suffix in SOURCE_SUFFIXES
                       and "__pycache__" not in p.parts and p.is_file()
                       and p.relative_to(root).parts[0] not in skip)
        for p in files:
            h.update(f"{root.name}/{p.relative_to(root).as_posix()}".encode() + b"\0")
            h.update(p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _git_describe(where: Path) -> str | None:
    if not (where / ".git").exists():          # an installed package: no checkout of its own
        return None
    try:
        p = subprocess.run(["git", "-C", str(where), "describe", "--always", "--dirty",
                            "--abbrev=12"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return (p.stdout.strip() or None) if p.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_identity() -> dict:
    """{"source": hash of the flight code, "git": ``git describe --dirty`` or None}."""
    pkg = Path(__file__).resolve().parent.parent             # repc_companion/
    sim = _package_dir("repc_sim")
    roots = [pkg] + ([sim] if sim is not None else [])
    return {"source": source_hash(roots, NOT_FLIGHT_CODE), "git": _git_describe(pkg.parent)}
