"""`repc-companion logs`: one line per flight log, how each flight ended."""

from __future__ import annotations

import json
import os

from repc_companion.cli import main as cli_main
from repc_companion.report.logs_command import describe
from repc_companion.telemetry import schema
from repc_companion.telemetry.mcap_log import FlightLog


def _flight(path, *, events, n=300, mtime=None, cut=None):
    log = FlightLog(path, "quad3", flush_period_s=0.0, start=False)
    for k in range(n):
        t = 1.0 + 0.01 * k
        log.write("state", schema.state_message(t, pos_ned_m=[0, 0, -1], vel_ned_m_s=[0, 0, 0],
                                                cov_diag=[1e-4] * 6, vo_quality_pct=0))
        if k % 100 == 99:
            log._flush()
            log._checkpoint(sync=False)
    for t, kind, sev, data in events:
        log.write("events", schema.event_message(t, kind=kind, message=kind, severity=sev,
                                                 data=data))
    assert log.close()
    if cut is not None:
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * cut)])
    if mtime is not None:
        os.utime(path, (mtime, mtime))
    return path


def test_each_log_says_how_its_flight_ended(tmp_path, capsys):
    done = _flight(tmp_path / "flight-20261218T090000Z.mcap", mtime=1_000, events=[
        (0.0, "startup", "info", None),
        (2.0, "tracking_lost", "critical", None),
        (2.5, "handback_complete", "info", None),
        (3.9, "summary", "info", {"state": "stopped", "stop_reason": "tracking_lost: x"})])
    crashed = _flight(tmp_path / "flight-20261218T100000Z.mcap", mtime=2_000, n=400,
                      events=[], cut=0.6)
    (tmp_path / "notes.mcap").write_text("not a log\n" * 5)
    os.utime(tmp_path / "notes.mcap", (3_000, 3_000))

    r = describe(done)
    assert r["finished"] and r["vehicle"] == "quad3" and r["state"] == "stopped"
    assert r["stop_reason"] == "tracking_lost: x" and r["t_first_s"] == 0.0
    assert r["t_last_s"] == 3.99 and r["severe"]["critical"] == ["tracking_lost"]
    c = describe(crashed)
    assert not c["finished"] and c["state"] is None and 1.0 <= c["t_last_s"] < 4.99

    assert cli_main(["logs", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [x.split()[0] for x in lines] == [done.name, crashed.name, "notes.mcap"]  # by time
    assert "finished  stopped (tracking_lost: x)  [critical 1: tracking_lost]" in lines[0]
    assert "CUT SHORT (killed, crashed or still flying)  no closing summary" in lines[1]
    assert "unreadable: no MCAP records" in lines[2]

    assert cli_main(["logs", "--json", str(done)]) == 0
    assert json.loads(capsys.readouterr().out)["stop_reason"] == "tracking_lost: x"


def test_bad_paths_are_one_line(tmp_path, capsys):
    assert cli_main(["logs", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"repc-companion logs: {tmp_path / 'nope'}: no such file or directory"
    assert cli_main(["logs", str(tmp_path)]) == 1
    assert "no flight logs in" in capsys.readouterr().err
