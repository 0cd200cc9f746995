"""`repc-companion demo` as a user runs it: options that would only fail after the flight are
refused before it (one line, exit code 2); a signal stops the daemon and the plant and removes
the temporary directory; the exit code is 0 only for a completed mission; an expired
``--timeout`` says so.

The flights are the short ``hover`` scenario in lockstep on loopback.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from repc_companion.cli import main as cli_main
from repc_companion.demo import run as demo_run
from repc_companion.demo.run import flight_completed, stop_process

REPO = Path(__file__).resolve().parents[2]


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def no_flight(monkeypatch):
    """A refusal must come before the flight: flying fails the test."""
    def fly(*_a, **_k):
        raise AssertionError("the demo flew before refusing its options")
    monkeypatch.setattr(demo_run, "fly", fly)


@pytest.mark.parametrize("argv, message", [
    (["--log", "{tmp}/dir"],
     "--log {tmp}/dir: is a directory (give the file to write, e.g. {tmp}/dir/flight.mcap)"),
    (["--log", "{tmp}/file/f.mcap"], "--log {tmp}/file/f.mcap: {tmp}/file is not a directory"),
    (["--log", "{tmp}/file/sub/f.mcap"],
     "--log {tmp}/file/sub/f.mcap: cannot write in {tmp}/file/sub: Not a directory"),
    (["--log", "/dev/null"], "--log /dev/null: not a regular file"),
    (["--state-dir", "{tmp}/file"], "--state-dir {tmp}/file: not a directory"),
    (["--timeout", "0"], "--timeout must be > 0 s, got 0"),
    (["--timeout", "-1"], "--timeout must be > 0 s, got -1"),
    (["--timeout", "nan"], "--timeout must be > 0 s, got nan"),
])
def test_options_that_would_fail_after_the_flight_are_refused_before_it(
        argv, message, tmp_path, capsys, no_flight):
    tmp = tmp_path.resolve()
    (tmp / "file").write_text("")
    (tmp / "dir").mkdir()
    argv = [a.format(tmp=tmp) for a in argv]
    assert cli_main(["demo", "--scenario", "hover", *argv]) == 2
    assert _err_line(capsys) == f"repc-companion demo: {message.format(tmp=tmp)}"


def test_the_mission_complete_is_what_succeeds():
    done = {"final_state": "done",
            "stop_reason": "mission_complete: landed and disarmed: mission complete"}
    assert flight_completed(done)
    for other in ({**done, "stop_reason": "heartbeat_lost: heartbeat lost"},
                  {**done, "stop_reason": "handback_complete: hand-back (land) complete"},
                  {**done, "stop_reason": ""},
                  {**done, "final_state": "stopped"}):
        assert not flight_completed(other), other


def test_a_flight_handed_back_exits_1_with_its_stop_reason(tmp_path, capsys):
    """The tracking failsafe at 1 cm hands the hover back while climbing; the vehicle lands
    (final state done) but the mission was not flown: exit 1, the JSON summary still
    printed, the stop reason in one line. The merged log is written all the same (whole,
    no partial file left next to it)."""
    log = tmp_path / "new" / "sub" / "flight.mcap"
    rc = cli_main(["demo", "--scenario", "hover", "--json", "--timeout", "120",
                   "--log", str(log), "--set", "supervisor.tracking_error_max_m=0.01"])
    out = capsys.readouterr()
    assert rc == 1, out.err
    summary = json.loads(out.out)
    assert summary["final_state"] == "done"
    assert summary["stop_reason"].startswith("handback_complete:")
    err = out.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("repc-companion demo: the mission was not completed (final state "
                          "done, stopped by handback_complete:"), err
    assert log.stat().st_size > 0
    assert sorted(p.name for p in log.parent.iterdir()) == ["flight.mcap"]


def test_an_expired_timeout_is_named(capsys):
    """A 30 s hover cannot be flown in 1 s of wall time."""
    rc = cli_main(["demo", "--scenario", "hover", "--timeout", "1"])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.startswith("repc-companion demo: the daemon did not finish within --timeout 1 s"
                          ), err
    assert "exit None" not in err and "Traceback" not in err


def _cmdline(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()


def _children(pid: int) -> dict[int, str]:
    """{pid: command line} of the processes whose parent is ``pid`` (from /proc)."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == pid:
                out[int(stat.parent.name)] = _cmdline(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    return Path(f"/proc/{pid}").exists()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_stops_both_children_and_removes_the_temporary_directory(tmp_path, signum):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", TMPDIR=str(tmp_path))
    demo = subprocess.Popen([sys.executable, "-m", "repc_companion", "demo", "--scenario",
                             "hover", "--timeout", "120"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    children: dict[int, str] = {}
    try:
        deadline = time.monotonic() + 60
        workdir = None
        while time.monotonic() < deadline and demo.poll() is None:
            children = _children(demo.pid)
            daemon = [c for c in children.values() if "repc_companion run" in c]
            if daemon and any("repc_sim" in c for c in children.values()):
                workdir = Path(daemon[0].split("--config ", 1)[1].split()[0]).parent
                if (workdir / "daemon.log").stat().st_size > 0:   # the daemon is up
                    break
            time.sleep(0.05)
        else:
            pytest.fail(f"the demo's two children never came up: {children}, exit "
                        f"{demo.poll()}")
        assert len(children) == 2 and workdir.parent == tmp_path, children
        demo.send_signal(signum)
        _, err = demo.communicate(timeout=60)
        assert demo.returncode == 128 + signum, err
        name = signal.Signals(signum).name
        assert err.strip() == (f"repc-companion demo: stopped by {name}: the daemon and the "
                               "plant were stopped, the flight discarded"), err
        assert [pid for pid in children if _alive(pid)] == []
        assert not workdir.exists()
        assert list(tmp_path.glob("repc-demo-*")) == []
    finally:
        stop_process(demo)
        for pid, cmd in children.items():   # only what the demo left behind (a failure)
            with contextlib.suppress(OSError):
                if _cmdline(pid) == cmd:
                    os.kill(pid, signal.SIGKILL)
