"""Settings mistakes a user makes: one line naming the field (or the file) and the value, exit
code 2, never a traceback; and `check-config` refuses what the daemon would refuse at start.

In process (``cli.main``): nothing is started for these.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from repc_companion.cli import main as cli_main

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _config(tmp_path, **sections) -> Path:
    """configs/sitl.yaml with ``sections`` merged in (a value None deletes the section; a
    mission replaces the one there)."""
    cfg = yaml.safe_load((CONFIGS / "sitl.yaml").read_text())
    for name, values in sections.items():
        if values is None:
            cfg.pop(name, None)
        elif isinstance(values, dict) and isinstance(cfg.get(name), dict) and name != "mission":
            cfg[name] = {**cfg[name], **values}
        else:
            cfg[name] = values
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _one_line(capsys, argv) -> str:
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


CASES = {
    # the learners' own checks, which only building them made (run crashed, check-config passed)
    "lwpr length scales": ({"adaptation": {"kind": "lwpr", "lwpr": {"length_scales": [1, 2]}}},
                           "adaptation.lwpr.length_scales has 2 entries, the learner input "
                           "has 12 (x then u)"),
    "lowpass above Nyquist": ({"adaptation": {"lowpass_cutoff_hz": 500}},
                              "adaptation.lowpass_cutoff_hz must be in (0, 50) (Nyquist at "
                              "dt_s=0.01), got 500"),
    "mission type a list": ({"mission": {"type": ["a"]}},
                            "mission.type: must be one of ['hover', 'leg', 'waypoint_laps', "
                            "'circle', 'figure_eight', 'sequence', 'takeoff'], got ['a']"),
    "endpoints a string": ({"telemetry": {"listen_endpoints": "tcp/127.0.0.1:7447"}},
                           "telemetry.listen_endpoints must be a list of endpoint strings "
                           "(e.g. [tcp/127.0.0.1:7447]), got 'tcp/127.0.0.1:7447'"),
    "noise best above worst": ({"link": {"noise": {"sigma_pos_best_m": -1}}},
                               "link.noise.sigma_pos_best_m: need 0 < sigma_pos_best_m <= "
                               "sigma_pos_worst_m, got -1 and 0.5"),
    "mass below the airframe's minimum thrust": (
        {"vehicle": {"mass_kg": 0.0001}},
        "vehicle.mass_kg: 0.0001 kg weighs 0.0009807 N, not more than the minimum thrust of "
        "vehicle.params 'quadrotor_0_79kg' (1.5 N): too light for that airframe"),
    "an integer beyond float": ({"mission": {"type": "hover", "pos_ned_m": [0, 0, -1],
                                             "duration_s": 10 ** 400}},
                                "mission.duration_s: must be a finite number, got "),
}


@pytest.mark.parametrize("name", list(CASES))
def test_check_config_names_the_field(tmp_path, capsys, name):
    sections, expected = CASES[name]
    err = _one_line(capsys, ["check-config", str(_config(tmp_path, **sections))])
    assert err.startswith(f"repc-companion check-config: {expected}"), err


def test_a_flight_log_given_as_the_settings_file(tmp_path, capsys):
    log = tmp_path / "flight.mcap"
    log.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)))
    err = _one_line(capsys, ["check-config", str(log)])
    assert err == (f"repc-companion check-config: {log}: not a YAML settings file (not UTF-8 "
                   "text: byte 0x89 at offset 0)")


@pytest.mark.parametrize("command", ["demo", "evaluate"])
def test_a_set_value_that_is_not_yaml(tmp_path, capsys, command):
    argv = [command, "--set", "controller.alpha=[1"]
    if command == "evaluate":
        argv += ["--out", str(tmp_path / "out")]
    err = _one_line(capsys, argv)
    assert err == (f"repc-companion {command}: --set 'controller.alpha=[1': the value is not "
                   "valid YAML (expected ',' or ']', but got '<stream end>')")
