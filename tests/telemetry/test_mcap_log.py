import json
import math

import numpy as np
import pytest
from mcap.writer import Writer

from repc_companion.telemetry import schema
from repc_companion.telemetry.mcap_log import FlightLog, merge_logs, read_channels

VID = "logquad"
NAN = math.nan


def _state(t):
    return schema.state_message(t, pos_ned_m=[t, 0, -1], vel_ned_m_s=[1, 0, 0],
                                cov_diag=[NAN] * 6, vo_quality_pct=50)


def test_round_trip_all_channels(tmp_path):
    path = tmp_path / "flight.mcap"
    log = FlightLog(path, VID)
    try:
        for i in range(100):
            t = i * 0.01
            assert log.write("state", _state(t))
            log.write("control", schema.control_message(
                t, u_ned_m_s2=[0, 0, -9.8], controller_index=i % 3 - 1, hit=i % 3 > 0,
                query_us=3.0, cycle_us=200.0, mode="offboard"))
            if i % 10 == 0:
                log.write("tube", schema.tube_message(t, delta_x=np.full((4, 6), 0.1),
                                                      delta_u=np.zeros((3, 3))))
        log.write("events", schema.event_message(0.5, kind="mode_change", message="x"))
        assert log.write("nope", _state(0)) is False
    finally:
        assert log.close(timeout_s=5.0)
    ch = read_channels(path)
    assert set(ch) == {f"repc/{VID}/{c}" for c in ("state", "control", "tube", "events")}
    states = ch[f"repc/{VID}/state"]
    assert len(states) == 100 and len(ch[f"repc/{VID}/tube"]) == 10
    assert [s["t_s"] for s in states] == pytest.approx([i * 0.01 for i in range(100)])
    assert states[5]["cov_diag"] == [None] * 6 and states[5]["pos_ned_m"][0] == 0.05
    assert ch[f"repc/{VID}/control"][0]["controller_index"] == -1
    assert log.status()["written"] == 211 and log.status()["errors"] == 1


def test_overflow_drops_oldest_and_counts(tmp_path):
    path = tmp_path / "small.mcap"
    log = FlightLog(path, VID, queue_size=10, start=False)  # writer not running: queue fills
    try:
        for i in range(25):
            log.write("state", _state(float(i)))
        assert log.dropped == 15 and log.enqueued == 25
    finally:
        assert log.close(timeout_s=5.0)
    assert log.write("state", _state(99.0)) is False  # closed: refused, counted
    states = read_channels(path)[f"repc/{VID}/state"]
    assert [s["t_s"] for s in states] == [float(i) for i in range(15, 25)]


def test_merge_with_plant_truth(tmp_path):
    ours = tmp_path / "daemon.mcap"
    truth = tmp_path / "truth.mcap"
    merged = tmp_path / "merged.mcap"
    with FlightLog(ours, VID) as log:
        for i in range(0, 10, 2):
            log.write("state", _state(float(i)))
    with open(truth, "wb") as f:  # what the simulator writes: plain MCAP JSON
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="repc_sim.truth", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic=f"repc/{VID}/truth", message_encoding="json",
                                 schema_id=sid)
        for i in range(1, 10, 2):
            w.add_message(cid, log_time=int(i * 1e9), publish_time=int(i * 1e9),
                          data=json.dumps({"t_s": float(i), "pos_ned_m": [i, 0, 0]}).encode())
        w.finish()
    counts = merge_logs(merged, [ours, truth])
    assert counts == {f"repc/{VID}/state": 5, f"repc/{VID}/truth": 5}
    ch = read_channels(merged)
    assert [m["t_s"] for m in ch[f"repc/{VID}/truth"]] == [1.0, 3.0, 5.0, 7.0, 9.0]
    assert [m["t_s"] for m in ch[f"repc/{VID}/state"]] == [0.0, 2.0, 4.0, 6.0, 8.0]
    with pytest.raises(ValueError):
        merge_logs(ours, [ours, truth])
    only = merge_logs(tmp_path / "t.mcap", [ours, truth], topics=[f"repc/{VID}/truth"])
    assert only == {f"repc/{VID}/truth": 5}


def test_merged_order_is_by_log_time(tmp_path):
    from mcap.reader import make_reader

    a, b, out = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "o.mcap"
    with FlightLog(a, VID) as log:
        for t in (0.0, 0.3, 0.6):
            log.write("state", _state(t))
    with FlightLog(b, VID) as log:
        for t in (0.1, 0.2, 0.7):
            log.write("events", schema.event_message(t, kind="k", message="m"))
    merge_logs(out, [a, b])
    with open(out, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times) and len(times) == 6


def test_merge_renames_plant_events_apart(tmp_path):
    ours, plant, out = tmp_path / "d.mcap", tmp_path / "p.mcap", tmp_path / "m.mcap"
    with FlightLog(ours, VID) as log:
        log.write("events", schema.event_message(0.5, kind="mode_change", message="offboard"))
    with open(plant, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="repc_sim.event", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(topic=f"repc/{VID}/events", message_encoding="json",
                                 schema_id=sid)
        w.add_message(cid, log_time=int(0.2e9), publish_time=int(0.2e9),
                      data=b'{"t_s": 0.2, "text": "armed"}')
        w.finish()
    counts = merge_logs(out, [ours, plant],
                        renames=[None, {f"repc/{VID}/events": f"repc/{VID}/sim_events"}])
    assert counts == {f"repc/{VID}/events": 1, f"repc/{VID}/sim_events": 1}
    ch = read_channels(out)
    assert ch[f"repc/{VID}/sim_events"] == [{"t_s": 0.2, "text": "armed"}]
    assert ch[f"repc/{VID}/events"][0]["kind"] == "mode_change"
    with pytest.raises(ValueError):
        merge_logs(tmp_path / "x.mcap", [ours, plant], renames=[None])
