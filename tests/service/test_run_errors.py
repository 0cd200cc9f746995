"""`repc-companion run` start-up failures: one clear line, exit code 2, a readable log."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest
import yaml

from repc_companion.telemetry.mcap_log import read_channels


def _run(tmp_path, link_url, log_path=None, **sections):
    cfg = {"link": {"url": link_url}, "log": {"path": str(log_path or tmp_path / "f.mcap")},
           "persistence": {"state_dir": str(tmp_path / "state")},
           "telemetry": {"listen_endpoints": ["tcp/127.0.0.1:0"]}}
    for name, values in sections.items():
        cfg[name] = {**cfg.get(name, {}), **values}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return subprocess.run([sys.executable, "-m", "repc_companion", "run", "--config", str(path)],
                          capture_output=True, text=True, timeout=60)


def _check_log(tmp_path):
    events = read_channels(tmp_path / "f.mcap")["repc/vehicle1/events"]   # a complete MCAP
    assert [e["kind"] for e in events] == ["startup"]
    assert not (tmp_path / "state" / "experience_db.json").exists()


def test_serial_link_without_pyserial_is_one_clear_line(tmp_path):
    if importlib.util.find_spec("serial") is not None:
        pytest.skip("pyserial is installed here")
    r = _run(tmp_path, str(tmp_path / "ttyNOPE0"))
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == (
        f"repc-companion run: link {tmp_path / 'ttyNOPE0'}: a serial link needs pyserial "
        "(pip install pyserial)")
    _check_log(tmp_path)


def test_udp_port_in_use_is_one_clear_line(tmp_path):
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = _run(tmp_path, f"udpin:127.0.0.1:{port}")
    assert r.returncode == 2, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"repc-companion run: link udpin:127.0.0.1:{port}:"), last
    assert "Traceback" not in r.stderr
    _check_log(tmp_path)


def test_unusable_log_path_is_one_clear_line_naming_it(tmp_path):
    blocker = tmp_path / "logs"
    blocker.write_text("a file where the log directory should be")
    r = _run(tmp_path, "udpin:127.0.0.1:0", log_path=blocker / "f.mcap")
    assert r.returncode == 2, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"repc-companion run: log.path '{blocker / 'f.mcap'}': "), last
    assert "Traceback" not in r.stderr and "link" not in last


def test_a_missing_signing_key_names_the_setting(tmp_path):
    r = _run(tmp_path, "udpin:127.0.0.1:0", link={"url": "udpin:127.0.0.1:0",
                                                  "signing_key": str(tmp_path / "no.key")})
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == (
        f"repc-companion run: link.signing_key: cannot read '{tmp_path / 'no.key'}' (No such "
        "file or directory)")
    assert "Traceback" not in r.stderr and "FATAL" not in r.stderr


def test_a_state_dir_that_is_a_file_names_the_setting_and_moves_nothing(tmp_path):
    blocker = tmp_path / "state_file"
    blocker.write_text("a file where the state directory should be")
    r = _run(tmp_path, "udpin:127.0.0.1:0", persistence={"state_dir": str(blocker)})
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == (
        f"repc-companion run: persistence.state_dir: cannot use "
        f"{blocker / 'experience_db.json'} (Not a directory)")
    assert "Traceback" not in r.stderr and "FATAL" not in r.stderr
    assert blocker.read_text().startswith("a file")            # untouched, nothing moved
    assert not [p for p in tmp_path.iterdir() if "rejected" in p.name]
