"""`repc-companion report` on a short lockstep SITL flight (one linear_noise lap, seeded,
loopback), plus the error cases, and `repc-companion monitor --once` against that live
flight's telemetry.

One flight for the module (~15-30 s wall): the demo's own ``fly`` with ``--log``; the
monitor runs as a separate process connected to the daemon's Zenoh endpoint meanwhile.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from repc_companion.cli import main as cli_main
from repc_companion.demo.metrics import flight_details, flight_metrics, mission_laps
from repc_companion.demo.run import fly, free_port, stop_process
from repc_companion.report.summary import lap_table
from repc_companion.telemetry.mcap_log import merge_logs, read_channels, read_metadata

PLOTS = ("tracking.png", "velocity_limits.png", "controller_index.png", "timing.png",
         "database.png", "intermediate_per_lap.png", "events.png")
VEHICLE = "sitl1"


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    root = tmp_path_factory.mktemp("flight")
    zport = free_port(socket.SOCK_STREAM)
    mon = subprocess.Popen(
        [sys.executable, "-m", "repc_companion", "monitor", "--vehicle", VEHICLE, "--mode",
         "peer", "--connect", f"tcp/127.0.0.1:{zport}", "--once", "--timeout", "90"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = root / "flight.mcap"
    args = argparse.Namespace(scenario="linear_noise", controller="robust-epc", seed=0,
                              log=str(log), state_dir=None, realtime=False, flavour="px4",
                              timeout=90.0, json=True,
                              set=["mission.laps=1",
                                   f"telemetry.listen_endpoints=[tcp/127.0.0.1:{zport}]"])
    try:
        for attempt in (1, 2):   # one retry: a heavily loaded machine can starve the lockstep link
            work = root / f"work{attempt}"
            work.mkdir()
            try:
                summary = fly(args, work)
                break
            except RuntimeError as exc:
                if attempt == 2:
                    raise
                print(f"flight attempt 1 failed, retrying: {str(exc)[:300]}")
        out, err = mon.communicate(timeout=60)
    finally:
        stop_process(mon)
    return {"log": log, "summary": summary, "monitor": (mon.returncode, out, err),
            "root": root}


@pytest.fixture(scope="module")
def report(flight):
    out = flight["root"] / "report"
    assert cli_main(["report", str(flight["log"]), "--out", str(out)]) == 0
    return out


def _metrics_table(md: str) -> dict:
    sec = md.split("## Metrics", 1)[1].split("##", 1)[0]
    return dict(re.findall(r"^\| (\w+) \| (.+) \|$", sec, re.MULTILINE))


def test_report_writes_every_plot_non_trivially(report):
    import matplotlib.image as mpimg

    for name in PLOTS:
        p = report / name
        assert p.exists() and p.stat().st_size > 8000, name
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = mpimg.imread(p)
        assert img.shape[0] > 200 and img.shape[1] > 300, (name, img.shape)
        assert float(np.std(img[..., :3])) > 0.02, f"{name} looks blank"


def test_summary_carries_the_truth_metrics_of_demo_metrics(flight, report):
    md = (report / "summary.md").read_text()
    assert "metrics from the plant's ground truth" in md
    ch = read_channels(flight["log"])
    truth = next(v for k, v in ch.items() if k.endswith("/truth"))
    control = ch[f"repc/{VEHICLE}/control"]
    cfg = json.loads(read_metadata(flight["log"])["repc.flight"]["config"])
    want = flight_metrics(truth, control, cfg["constraints"]["vel_max_m_s"])
    got = json.loads((report / "metrics.json").read_text())
    assert got["metrics_source"] == "truth"
    assert got["metrics"] == want
    # The same numbers as the demo's own summary of this flight ...
    for k in ("violations", "violating_steps", "max_violation", "tracking_rms_m",
              "controlled_s", "intermediate_steps_per_lap"):
        assert got["metrics"][k] == flight["summary"][k], k
    # ... and in the markdown table.
    table = _metrics_table(md)
    assert int(table["violating_steps"]) == want["violating_steps"]
    assert float(table["tracking_rms_m"]) == pytest.approx(want["tracking_rms_m"], rel=1e-3)
    assert got["daemon"]["db_size"] == flight["summary"]["db_size"]
    # Per lap: the campaign's figures (flight_details over the mission laps), in the table.
    laps = flight_details(truth, mission_laps(control), cfg["constraints"]["vel_max_m_s"])
    assert len(got["laps"]) == len(laps["laps"]) >= 1
    for row, ref in zip(got["laps"], laps["laps"]):
        assert row == {k: ref[k] for k in row}
        assert row["cross_track_rms_m"] is not None and row["violating_steps"] is not None
    rows = re.findall(r"^\| (\d+) \| (\d+) \| ([\d.]+) \| ([\d.]+) \|",
                      md.split("## Per lap", 1)[1].split("##", 1)[0], re.MULTILINE)
    assert [int(r[0]) for r in rows] == [lap["lap"] + 1 for lap in laps["laps"]]
    assert [float(r[3]) for r in rows] == pytest.approx(
        [lap["cross_track_rms_m"] for lap in laps["laps"]], rel=1e-3)
    # The events list: the daemon's and the plant's.
    assert "| daemon | info | startup |" in md and "| plant |" in md
    assert "mission_finished" in md or "done" in md
    # The process-noise measurement: the one fit-process-noise prints for this log.
    from repc_companion.adaptation.process_noise_command import measure
    _s, level, fit = measure(str(flight["log"]), None)
    pn = got["process_noise"]
    assert pn["steps"] == list(fit.steps) and pn["level_m_s2"] == level.tolist()
    assert pn["level_needed_m_s2"] == pytest.approx(fit.level_m_s2.tolist(), abs=1e-4)
    sec = md.split("## Process noise W", 1)[1].split("\n## ", 1)[0]
    assert "level matching stage 25" in sec and "suggested: controller." in sec


def test_a_log_without_truth_gets_the_estimate_based_report(flight, tmp_path):
    daemon_only = tmp_path / "daemon_only.mcap"
    topics = [k for k in read_channels(flight["log"]) if k.startswith(f"repc/{VEHICLE}/")]
    merge_logs(daemon_only, [flight["log"]], topics=topics)
    out = tmp_path / "rep"
    assert cli_main(["report", str(daemon_only), "--out", str(out),
                     "--vel-max-m-s", "1,1,1"]) == 0
    md = (out / "summary.md").read_text()
    assert "metrics from the estimate" in md and "no truth channel" in md
    for name in PLOTS:
        assert (out / name).stat().st_size > 8000, name
    got = json.loads((out / "metrics.json").read_text())
    assert got["metrics_source"] == "estimate"
    ch = read_channels(daemon_only)
    assert got["metrics"] == flight_metrics(ch[f"repc/{VEHICLE}/state"],
                                            ch[f"repc/{VEHICLE}/control"], [1, 1, 1])
    # No settings and no --vel-max-m-s: violation metrics are unknown, not zero.
    out2 = tmp_path / "rep2"
    assert cli_main(["report", str(daemon_only), "--out", str(out2)]) == 0
    got2 = json.loads((out2 / "metrics.json").read_text())
    assert got2["metrics"]["violations"] is None and got2["vel_max_m_s"] is None
    assert got2["laps"] and all(r["violating_steps"] is None and r["max_violation"] is None
                                for r in got2["laps"])
    assert "violation metrics n/a" in (out2 / "summary.md").read_text()
    # No settings: W is not measured, and the report says how to measure it.
    assert "skipped" in got2["process_noise"]
    assert "Not measured:" in (out2 / "summary.md").read_text()


def test_the_daemons_own_log_carries_its_settings(flight, tmp_path):
    """A real flight's log (the daemon's own, no truth) gives the violation metrics too: the
    daemon writes its settings, limits in effect included, as the repc.flight metadata."""
    daemon_log = sorted(flight["root"].glob("work*/daemon.mcap"))[-1]
    cfg = json.loads(read_metadata(daemon_log)["repc.flight"]["config"])
    assert cfg["constraints"]["vel_max_m_s"] == [2.0, 2.0, 1.0]         # linear_noise
    out = tmp_path / "rep"
    assert cli_main(["report", str(daemon_log), "--out", str(out)]) == 0
    got = json.loads((out / "metrics.json").read_text())
    assert got["metrics_source"] == "estimate" and got["vel_max_m_s"] == [2.0, 2.0, 1.0]
    assert got["metrics"]["violations"] is not None


def test_lap_table_rows_and_unknowns():
    laps = [{"lap": 0, "steps": 521, "tracking_rms_m": 0.1234, "cross_track_rms_m": 0.052,
             "cross_track_mean_m": [-0.017, 0.005, -0.008], "intermediate_steps": 3,
             "violating_steps": 0, "max_violation": 0.0},
            {"lap": 1, "steps": 471, "tracking_rms_m": None, "cross_track_rms_m": None,
             "cross_track_mean_m": [None, None, None], "intermediate_steps": 0,
             "violating_steps": None, "max_violation": None}]
    lines = lap_table(laps)
    assert lines[0].startswith("| lap | control steps |") and len(lines) == 4
    assert lines[2] == "| 1 | 521 | 0.1234 | 0.052 | -0.017 / +0.005 / -0.008 | 3 | 0 | 0 |"
    assert lines[3] == "| 2 | 471 | n/a | n/a | n/a | 0 | n/a | n/a |"
    assert lap_table([]) == ["No laps: the mission has none (hover) or was not flown."]


def _one_line_error(capsys, argv) -> str:
    capsys.readouterr()
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_bad_inputs_are_one_line_exit_2(flight, tmp_path, capsys):
    missing = tmp_path / "nope.mcap"
    err = _one_line_error(capsys, ["report", str(missing), "--out", str(tmp_path / "o")])
    assert str(missing) in err and "no such file" in err
    text = tmp_path / "notes.mcap"
    text.write_text("this is not an mcap file\n" * 20)
    err = _one_line_error(capsys, ["report", str(text), "--out", str(tmp_path / "o")])
    assert str(text) in err and "not a readable MCAP" in err
    cut = tmp_path / "header_only.mcap"
    cut.write_bytes(Path(flight["log"]).read_bytes()[:40])   # a crash right after the start
    err = _one_line_error(capsys, ["report", str(cut), "--out", str(tmp_path / "o")])
    assert str(cut) in err and ("not a readable MCAP" in err or "no daemon state" in err)
    err = _one_line_error(capsys, ["report", str(flight["log"]), "--out", str(tmp_path / "o"),
                                   "--vel-max-m-s", "1,x"])
    assert "--vel-max-m-s" in err and "'1,x'" in err
    assert not (tmp_path / "o").exists()


def test_a_log_cut_short_by_a_crash_gets_a_report_of_what_was_written(flight, tmp_path,
                                                                       capsys):
    """The daemon's own log (flushed every second), cut in the middle as a power loss would:
    the report covers the part written, says so, and its messages are the flight's first."""
    from mcap.reader import make_reader

    work = next(p for p in sorted(flight["root"].glob("work*")) if (p / "daemon.mcap").exists())
    whole = read_channels(work / "daemon.mcap")
    data = (work / "daemon.mcap").read_bytes()
    with open(work / "daemon.mcap", "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3, len(chunks)         # one a second: a flight of several seconds
    # Torn in the middle of the middle chunk (where the byte half falls depends on how fast
    # the lockstep flight ran, so the cut follows the chunks, not the bytes).
    torn = chunks[len(chunks) // 2]
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: torn.chunk_start_offset + torn.chunk_length // 2])
    out = tmp_path / "rep"
    capsys.readouterr()
    assert cli_main(["report", str(cut), "--out", str(out), "--vel-max-m-s", "2,2,2"]) == 0
    err = capsys.readouterr().err
    assert "not finished by its writer" in err and str(cut) in err
    md = (out / "summary.md").read_text()
    assert md.splitlines()[2].startswith("**The log is incomplete:**")
    got = json.loads((out / "metrics.json").read_text())
    assert "messages read" in got["unfinished"]
    part = read_channels(cut)
    key = f"repc/{VEHICLE}/control"
    n = len(part[key])
    # every chunk before the torn one, none from it (bounds by the chunks' times)
    t_ns = [round(m["t_s"] * 1e9) for m in whole[key]]
    kept_end = max(c.message_end_time for c in chunks[: len(chunks) // 2])
    lo = sum(t < torn.message_start_time for t in t_ns)
    hi = sum(t <= kept_end for t in t_ns)
    assert 0 < lo <= n <= hi < len(whole[key]), (lo, n, hi)
    assert part[key] == whole[key][:n]
    for name in PLOTS:
        assert (out / name).stat().st_size > 8000, name


def test_missing_matplotlib_is_one_line_naming_the_extra(flight, tmp_path, capsys,
                                                          monkeypatch):
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    err = _one_line_error(capsys, ["report", str(flight["log"]), "--out", str(tmp_path / "o")])
    assert "pip install 'repc-companion[plot]'" in err


def test_monitor_once_shows_the_live_flight(flight):
    rc, out, err = flight["monitor"]
    assert rc == 0, err[-2000:]
    print(out)
    lines = out.rstrip("\n").splitlines()
    assert all(len(x) == 80 for x in lines), [len(x) for x in lines]
    text = "\n".join(lines)
    assert "ALIVE" in text
    assert re.search(r"^mode      (takeoff|mission|landing|preflight|arming)", text, re.M), text
    assert re.search(r"^database  size \d+ / \d+", text, re.M), text
    assert re.search(r"cycle us  p50 \d+  p99 \d+", text), text
    assert "malformed 0" in text
