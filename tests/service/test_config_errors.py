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
                           "adaptation.lwpr.length_scales: must be 9 numbers (position, "
                           "velocity and input, 3 each), got [1, 2]"),
    "lwpr not a mapping": ({"adaptation": {"kind": "lwpr", "lwpr": 5}},
                           "adaptation.lwpr: must be a mapping, got 5"),
    # NaN passes every bound test; the yaw went into the attitude setpoint (level, hover thrust)
    "a NaN yaw": ({"vehicle": {"yaw_deg": float("nan")}},
                  "vehicle.yaw_deg: Input should be a finite number, got nan"),
    "a state rate that is not the loop's": (
        {"link": {"odometry_rate_hz": 50}},
        "link.odometry_rate_hz: must be loop.rate_hz (100) with loop.trigger 'state'"),
    "a fallback before every sample": (
        {"loop": {"state_timeout_s": 0.01}},
        "loop.state_timeout_s: must be more than one sample period (0.01 s)"),
    "no climb left": ({"vehicle": {"hover_throttle": 0.99}},
                      "vehicle.hover_throttle: 0.99 at 0.79 kg leaves 0.149 m/s^2 of climb"),
    "a database file elsewhere": ({"persistence": {"database_file": "/tmp/x.txt"}},
                                  "persistence.database_file: must be a file name (no "
                                  "directory: the file lives in persistence.state_dir), got "
                                  "'/tmp/x.txt'"),
    "a heartbeat timeout below its period": (
        {"supervisor": {"heartbeat_timeout_s": 0.5}},
        "supervisor.heartbeat_timeout_s: must be more than the 1 s between an autopilot's "
        "heartbeats, got 0.5"),
    "a missing signing key": ({"link": {"signing_key": "/nonexistent/key"}},
                              "link.signing_key: cannot read '/nonexistent/key'"),
    "a removed setting": ({"link": {"max_state_age_s": 0.05}},
                          "link.max_state_age_s: no longer a setting"),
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
    # a quoted YAML boolean: Python's bool("false") is True (multicast scouting came on)
    "a quoted boolean": ({"telemetry": {"multicast_scouting": "false"}},
                         "telemetry.multicast_scouting: must be true or false, got 'false'"),
    "a word for a rate": ({"telemetry": {"tube_max_hz": "fast"}},
                          "telemetry.tube_max_hz: must be a number, got 'fast'"),
    "a NaN rate": ({"telemetry": {"tube_max_hz": float("nan")}},
                   "telemetry.tube_max_hz: must be a number, not NaN, got nan"),
    "a negative rate": ({"telemetry": {"tube_max_hz": -1}},
                        "telemetry.tube_max_hz must be a number >= 0 (0: no limit), got -1"),
    # close() at shutdown: inf crashed the shutdown (OverflowError) before the link closed
    "an endless close": ({"telemetry": {"close_timeout_s": float("inf")}},
                         "telemetry.close_timeout_s must be a number in (0, 10], got inf"),
    "a float count": ({"telemetry": {"queue_size": 5.0}},
                      "telemetry.queue_size: must be an integer, got 5.0"),
    "a json5 entry that is not a pair": ({"telemetry": {"json5_overrides": [["mode"]]}},
                                         "telemetry.json5_overrides: each entry must be a "
                                         "[config path, json5] pair, got ('mode',)"),
    "json5 zenoh refuses": ({"telemetry": {"json5_overrides": [["mode", "peer"]]}},
                            "telemetry: zenoh config 'mode' = 'peer': "),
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


def test_json5_overrides_take_yaml_values(tmp_path, capsys):
    """A value that is not a string is written as JSON (YAML's false is json5's false, not
    Python's "False"); a mapping works as well as a list of pairs."""
    from repc_companion.config import load_settings

    path = _config(tmp_path, telemetry={"json5_overrides": [
        ["scouting/multicast/enabled", False], ["access_control", {"enabled": False}],
        ["transport/link/tls/root_ca_certificate", '"/etc/repc/ca.pem"']]})
    assert cli_main(["check-config", str(path)]) == 0
    assert load_settings(path).telemetry.json5_overrides == (
        ("scouting/multicast/enabled", "false"), ("access_control", '{"enabled": false}'),
        ("transport/link/tls/root_ca_certificate", '"/etc/repc/ca.pem"'))
    path = _config(tmp_path, telemetry={"json5_overrides": {"transport/link/tx/lease": 10000}})
    assert load_settings(path).telemetry.json5_overrides == (("transport/link/tx/lease",
                                                              "10000"),)


@pytest.mark.parametrize("text", ["", "# the rest of the file was lost\n", "---\n"])
def test_an_empty_settings_file_is_refused(tmp_path, capsys, text):
    """A truncated file would otherwise fly the embedded defaults (loop.start auto)."""
    path = tmp_path / "empty.yaml"
    path.write_text(text)
    err = _one_line(capsys, ["check-config", str(path)])
    assert err == (f"repc-companion check-config: {path}: the settings file is empty (no "
                   "setting in it)")


def test_a_key_given_twice_is_refused(tmp_path, capsys):
    path = tmp_path / "twice.yaml"
    path.write_text("controller:\n  alpha: 0.01\nsupervisor: {}\ncontroller:\n  horizon: 20\n")
    err = _one_line(capsys, ["check-config", str(path)])
    assert err == (f"repc-companion check-config: {path}: line 4 not valid YAML ('controller' "
                   "is given twice in one mapping)")


def test_exponent_numbers_are_numbers(tmp_path):
    """YAML 1.1 reads 1e-3 (no dot) as a string; settings read it as the number."""
    from repc_companion.config import load_settings

    path = tmp_path / "e.yaml"
    path.write_text("controller:\n  alpha: 1e-3\nsupervisor:\n  recover_s: 2e-1\n"
                    "link:\n  noise: {sigma_pos_best_m: 2E-3}\n")
    s = load_settings(path)
    assert s.controller.alpha == 1e-3 and s.supervisor.recover_s == 0.2
    assert s.noise.sigma_pos_best_m == 0.002


def test_check_config_says_how_the_daemon_starts(tmp_path, capsys):
    assert cli_main(["check-config", str(CONFIGS / "companion_px4.yaml")]) == 0
    out = capsys.readouterr().out
    assert "trigger state; start on_arm: nothing is commanded until the pilot arms" in out
    assert cli_main(["check-config", str(CONFIGS / "sitl.yaml")]) == 0
    assert "start auto: arms and flies as soon as" in capsys.readouterr().out
