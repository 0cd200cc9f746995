"""The layer rule of DESIGN.md section 1, checked on the source tree."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / "repc_companion"
IMPORT = re.compile(r"^\s*(?:import|from)\s+([A-Za-z_][\w.]*)", re.MULTILINE)


def _imports(path: pathlib.Path) -> set[str]:
    return {m.group(1).split(".")[0] for m in IMPORT.finditer(path.read_text())}


def test_pure_layers_import_no_io():
    banned = {"asyncio", "socket", "zenoh", "pymavlink", "mavsdk", "threading", "selectors"}
    for layer in ("control", "adaptation", "vehicle"):
        for path in (PKG / layer).rglob("*.py"):
            bad = _imports(path) & banned
            assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_pymavlink_and_zenoh_stay_in_their_layers():
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG).parts
        mods = _imports(path)
        if "pymavlink" in mods:
            assert rel[0] == "link", f"{path} imports pymavlink"
        if "zenoh" in mods:
            assert rel[0] == "telemetry", f"{path} imports zenoh"
        assert "repc_sim" not in mods, f"{path} imports the simulator"


def test_package_imports():
    import repc_companion

    assert repc_companion.__version__
