"""Deployment files: the systemd unit and the flight configurations."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from repc_companion.cli import main as cli_main
from repc_companion.config import load_settings

from ._daemon import REPO

UNIT = REPO / "systemd" / "repc-companion.service"
INSTALLED_BIN = "/opt/repc-companion/.venv/bin/repc-companion"
FLIGHT_CONFIGS = ["companion_px4.yaml", "companion_ardupilot.yaml"]


def _unit() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    cp.optionxform = str
    cp.read_string(UNIT.read_text())
    return cp


def test_unit_settings():
    s = _unit()["Service"]
    assert s["Type"] == "notify"
    assert s["ExecStart"] == f"{INSTALLED_BIN} run --config /etc/repc-companion/config.yaml"
    assert s["Restart"] == "on-failure"
    assert s["User"] == "repc" and "dialout" in s["SupplementaryGroups"].split()
    assert s["StateDirectory"] == "repc-companion"
    assert float(s["WatchdogSec"].rstrip("s")) >= 1.0
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp", "ProtectKernelTunables",
                "ProtectKernelModules", "ProtectControlGroups"):
        assert s[key] == "yes", key
    assert s["ProtectSystem"] == "strict"
    assert set(s["RestrictAddressFamilies"].split()) == {"AF_UNIX", "AF_INET", "AF_INET6",
                                                         "AF_NETLINK"}
    assert s["CPUSchedulingPolicy"] == "fifo" and int(s["LimitRTPRIO"]) >= int(
        s["CPUSchedulingPriority"])
    assert "RestrictRealtime" not in s        # would forbid the FIFO policy


@pytest.mark.parametrize("name", FLIGHT_CONFIGS)
def test_flight_configs_pass_check_config_and_match_the_unit(name, capsys):
    path = REPO / "configs" / name
    assert cli_main(["check-config", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"{path}: OK" in out
    assert "tracking 3 m for 1 s" in out and "earlier ones kept: 20" in out
    s = load_settings(path)
    # The unit's StateDirectory=repc-companion is where the database must live, its
    # LogsDirectory=repc-companion the flight log.
    assert s.persistence.state_dir == "/var/lib/repc-companion"
    assert s.log.path.startswith("/var/log/repc-companion/")
    # Real time: deadlines, or one cycle per sample with a fallback cycle within two periods
    # when samples stop (the lockstep timeout of 0.25 s would drop setpoints to 4 Hz).
    assert s.loop.trigger == "deadline" or s.loop.state_timeout_s <= 2.0 / s.loop.rate_hz
    assert s.link.url.startswith("/dev/ttyTHS1")
    assert s.supervisor.autopilot == name.removeprefix("companion_").removesuffix(".yaml")


def test_ardupilot_config_documents_guid_options():
    text = (REPO / "configs" / "companion_ardupilot.yaml").read_text()
    assert "GUID_OPTIONS" in text and "value 8" in text
    assert load_settings(REPO / "configs" / "companion_ardupilot.yaml").supervisor \
        .offboard_mode_name == "GUIDED_NOGPS"


def test_systemd_analyze_verify(tmp_path):
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze is not installed here (apt-get install systemd)")
    unit = tmp_path / UNIT.name
    text = UNIT.read_text()
    if not Path(INSTALLED_BIN).exists():
        # verify checks that ExecStart's binary exists: point it at this checkout's entry
        # point; that one path is the only difference from the shipped unit.
        local = Path(sys.executable).with_name("repc-companion")
        assert local.exists(), local
        text = text.replace(INSTALLED_BIN, str(local))
        assert text.count(str(local)) == 1
    unit.write_text(text)
    r = subprocess.run([exe, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    print(r.stdout, r.stderr)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == "", r.stderr        # no warnings either
