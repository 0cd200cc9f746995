"""TelemetryPublisher on loopback: explicit endpoints, multicast scouting off, bounded waits."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import zenoh

from repc_companion.telemetry import schema
from repc_companion.telemetry.publisher import (
    DEGRADED,
    UP,
    TelemetryPublisher,
    build_zenoh_config,
)
from repc_companion.telemetry.settings import TelemetrySettings

from .zhelp import Collector, free_port, peer_session, wait_until

VID = "testquad"


@contextlib.contextmanager
def publisher(**kw):
    port = free_port()
    s = TelemetrySettings(vehicle_id=VID, listen_endpoints=(f"tcp/127.0.0.1:{port}",), **kw)
    pub = TelemetryPublisher(s)
    try:
        yield pub, f"tcp/127.0.0.1:{port}"
    finally:
        assert pub.close(timeout_s=3.0), "publisher did not close in time"


def state(t=0.0):
    return schema.state_message(t, pos_ned_m=[1, 2, -3], vel_ned_m_s=[0, 0, 0],
                                cov_diag=[0.01] * 3 + [np.nan] * 3, vo_quality_pct=80)


def control(t=0.0):
    return schema.control_message(t, u_ned_m_s2=[0, 0, -9.81], controller_index=3, hit=True,
                                  query_us=4.0, cycle_us=250.0, mode="offboard")


def event(t=0.0):
    return schema.event_message(t, kind="mode_change", message="offboard", severity="info")


def publish_until(pub_fn, payload_fn, collector, pred, timeout_s=5.0) -> bool:
    """Publish every 20 ms until ``pred(items)`` (subscriptions propagate asynchronously)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub_fn(payload_fn(time.monotonic()))
        if collector.wait(pred, 0.02):
            return True
    return False


def test_subscriber_receives_state_control_events():
    with publisher() as (pub, ep), peer_session(ep) as sub_session:
        assert pub.wait_ready(3.0) and pub.state == UP
        col = Collector()
        sub = sub_session.declare_subscriber(f"repc/{VID}/**", col)
        try:
            assert publish_until(pub.publish_state, state, col,
                                 lambda it: any(k.endswith("/state") for k, _ in it))
            pub.publish_control(control(1.0))
            pub.publish_event(event(2.0))
            assert col.wait(lambda it: {k.rsplit("/", 1)[1] for k, _ in it}
                            >= {"state", "control", "events"})
            got = {k: schema.parse(v) for k, v in col.items}
            st = got[f"repc/{VID}/state"]
            assert st["pos_ned_m"] == [1, 2, -3] and st["cov_diag"][3] is None
            assert got[f"repc/{VID}/control"]["controller_index"] == 3
            assert got[f"repc/{VID}/events"]["kind"] == "mode_change"
            # the counter is bumped after put() returns, possibly after delivery
            assert wait_until(lambda: pub.published["events"] == 1) and pub.put_errors == 0
        finally:
            sub.undeclare()


def test_snapshot_queryable_answers_latest():
    with publisher() as (pub, ep), peer_session(ep) as s:
        assert pub.wait_ready(3.0)
        key = f"repc/{VID}/db/snapshot"

        def query():
            out = []
            for reply in s.get(key, timeout=2.0):
                r = reply.result
                out.append(("ok", r.payload.to_bytes()) if reply.ok else ("err",
                           r.payload.to_bytes()))
            return out

        # the queryable's declaration reaches the new session asynchronously: retry briefly
        assert wait_until(lambda: query() != [], timeout_s=3.0)
        assert query()[0][0] == "err"  # nothing set yet
        entry = schema.db_entry(0, [2, 7], 1.0, 3, 0.1)
        pub.set_db_snapshot(schema.db_message(5.0, revision=9, capacity=100, entries=[entry],
                                              kind="db_snapshot"))
        (kind, data), = query()
        snap = schema.parse(data)
        assert kind == "ok" and snap["type"] == "db_snapshot" and snap["revision"] == 9
        assert snap["entries"][0]["active_set"] == [2, 7]
        assert pub.snapshot_queries >= 2


def test_events_recent_answers_the_last_events_oldest_first_bounded():
    """A monitor that joins late asks ``events/recent``: the last ``events_history`` events
    in the order they were published, also those published before its session existed."""
    with publisher(events_history=4) as (pub, ep):
        assert pub.wait_ready(3.0)
        key = f"repc/{VID}/events/recent"
        kinds = [f"k{i}" for i in range(7)]
        for i, k in enumerate(kinds[:3]):
            pub.publish_event(schema.event_message(float(i), kind=k, message=f"m{i}"))
        with peer_session(ep) as s:
            def answer():
                return [schema.parse(r.ok.payload.to_bytes()) for r in s.get(key, timeout=2.0)
                        if r.ok is not None]

            assert wait_until(lambda: answer() != [], timeout_s=3.0)
            (m,) = answer()
            assert m["type"] == "events_recent" and m["schema"] == "repc.v1"
            assert [e["kind"] for e in m["events"]] == kinds[:3] and m["size"] == 3
            assert m["t_s"] == 2.0 and m["events"][1]["message"] == "m1"
            for i, k in enumerate(kinds[3:], start=3):
                pub.publish_event(schema.event_message(float(i), kind=k, message=f"m{i}"))
            (m,) = answer()
            assert [e["kind"] for e in m["events"]] == kinds[-4:]   # the oldest dropped
            assert pub.status()["events_queries"] >= 2


def test_events_recent_is_empty_before_any_event():
    with publisher() as (pub, ep), peer_session(ep) as s:
        assert pub.wait_ready(3.0)
        key = f"repc/{VID}/events/recent"
        got = []
        assert wait_until(lambda: got.extend(
            schema.parse(r.ok.payload.to_bytes()) for r in s.get(key, timeout=2.0)
            if r.ok is not None) or got, timeout_s=3.0)
        assert got[0]["events"] == [] and got[0]["size"] == 0 and got[0]["t_s"] is None


def test_liveliness_token_seen_and_withdrawn():
    port = free_port()
    s = TelemetrySettings(vehicle_id=VID, listen_endpoints=(f"tcp/127.0.0.1:{port}",))
    pub = TelemetryPublisher(s)
    try:
        assert pub.wait_ready(3.0)
        with peer_session(f"tcp/127.0.0.1:{port}") as other:
            col = Collector()
            lsub = other.liveliness().declare_subscriber(f"repc/{VID}/alive", col, history=True)
            try:
                assert col.wait(lambda it: len(it) >= 1), "liveliness token not seen"
                assert col.keys()[0] == f"repc/{VID}/alive"
                alive = [str(r.result.key_expr) for r in
                         other.liveliness().get(f"repc/{VID}/**", timeout=2.0) if r.ok]
                assert alive == [f"repc/{VID}/alive"]
                assert pub.close(timeout_s=3.0)
                # the token disappears with the publisher: a DELETE sample arrives
                assert col.wait(lambda it: len(it) >= 2), "token not withdrawn on close"
                assert "PUT" in col.kinds[0] and "DELETE" in col.kinds[1], col.kinds
            finally:
                lsub.undeclare()
    finally:
        pub.close(timeout_s=3.0)


def _max_call_s(fn, n):
    worst = 0.0
    t_all = time.perf_counter()
    for i in range(n):
        t = time.perf_counter()
        fn(i)
        worst = max(worst, time.perf_counter() - t)
    return worst, (time.perf_counter() - t_all) / n


def test_unreachable_router_costs_publish_nothing_client_mode():
    dead = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    s = TelemetrySettings(vehicle_id=VID, mode="client", listen_endpoints=(),
                          connect_endpoints=(dead,))
    pub = TelemetryPublisher(s)
    try:
        payload = state()
        worst, mean = _max_call_s(lambda i: pub.publish_state(payload), 2000)
        assert worst < 0.05 and mean < 500e-6, (worst, mean)
        assert pub.wait_ready(5.0) is False and pub.state == DEGRADED
        assert "zenoh open failed" in pub.error
        ev = pub.degraded_event(1.0)
        assert ev["kind"] == "telemetry_degraded" and "zenoh open failed" in ev["message"]
        assert pub.degraded_event(2.0) is None  # reported once
        assert pub.publish_state(payload) is False  # counting no-op
        total = sum(pub.dropped.values()) + pub.published["state"]
        assert pub.dropped["state"] >= 1 and total == 2001
    finally:
        assert pub.close(timeout_s=3.0)


def test_unreachable_peer_endpoint_costs_publish_nothing_peer_mode():
    dead = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    s = TelemetrySettings(vehicle_id=VID, listen_endpoints=(f"tcp/127.0.0.1:{port}",),
                          connect_endpoints=(dead,))
    pub = TelemetryPublisher(s)
    try:
        t0 = time.perf_counter()
        loop_iters = 0
        worst = 0.0
        while time.perf_counter() - t0 < 0.3:  # a "100 Hz loop" running while zenoh connects
            t = time.perf_counter()
            pub.publish_state(state(t))
            pub.publish_control(control(t))
            worst = max(worst, time.perf_counter() - t)
            loop_iters += 1
            time.sleep(0.002)
        assert loop_iters > 50 and worst < 0.05, (loop_iters, worst)
        assert pub.wait_ready(5.0)  # peer mode comes up and keeps retrying the dead peer
        assert wait_until(lambda: pub.published["state"] > 0)
    finally:
        assert pub.close(timeout_s=3.0)


def test_queue_overflow_drops_oldest_and_counts():
    port = free_port()
    s = TelemetrySettings(vehicle_id=VID, listen_endpoints=(f"tcp/127.0.0.1:{port}",),
                          queue_size=8)
    pub = TelemetryPublisher(s, start=False)  # consumer not running: the queue fills
    try:
        for i in range(20):
            assert pub.publish_state(state(float(i))) is True
        pub.publish_event(event(99.0))
        assert pub.dropped["state"] == 13 and pub.enqueued["state"] == 20
        assert [p["t_s"] for _, p in pub._queue][:2] == [13.0, 14.0]  # oldest went first
        pub.start()
        assert pub.wait_ready(3.0)
        assert wait_until(lambda: pub.published["state"] == 7 and pub.published["events"] == 1)
        assert pub.status()["dropped"]["state"] == 13
    finally:
        assert pub.close(timeout_s=3.0)


def test_tube_rate_limit_and_db_on_change():
    now = [0.0]
    s = TelemetrySettings(vehicle_id=VID, listen_endpoints=(), tube_max_hz=10.0)
    pub = TelemetryPublisher(s, clock=lambda: now[0], start=False)
    try:
        tube = schema.tube_message(0, delta_x=np.zeros((3, 6)), delta_u=np.zeros((2, 3)))
        sent = 0
        for _ in range(100):  # 1 s at 100 Hz
            sent += pub.publish_tube(tube)
            now[0] += 0.01
        assert 9 <= sent <= 11 and pub.rate_limited == 100 - sent
        db = schema.db_message(0, revision=1, capacity=10, entries=[])
        assert pub.publish_db(db) and not pub.publish_db(db)
        assert pub.publish_db(schema.db_message(0, revision=2, capacity=10, entries=[]))
        assert pub.unchanged_db == 1 and pub.enqueued["db"] == 2
    finally:
        pub.close(timeout_s=3.0)


def test_bad_json5_fragment_degrades_with_reason():
    s = TelemetrySettings(vehicle_id=VID, listen_endpoints=(),
                          json5_overrides=(("transport/link/tls/root_ca_certificate", "{{"),))
    with pytest.raises(ValueError, match="root_ca_certificate"):
        build_zenoh_config(s)
    pub = TelemetryPublisher(s)
    try:
        assert pub.wait_ready(3.0) is False and pub.state == DEGRADED
        assert "root_ca_certificate" in pub.error
        assert pub.publish_event(event()) is False and pub.dropped["events"] == 1
    finally:
        assert pub.close(timeout_s=3.0)


def test_disabled_publisher_is_a_noop():
    pub = TelemetryPublisher(TelemetrySettings(vehicle_id=VID, enabled=False))
    assert pub.state == "disabled" and pub.publish_state(state()) is False
    assert pub.close(timeout_s=1.0)


def test_publish_never_raises_on_unencodable_payload():
    with publisher() as (pub, _ep):
        assert pub.wait_ready(3.0)
        assert pub.publish_state({"schema": "repc.v1", "t_s": 0, "bad": object()})
        assert wait_until(lambda: pub.put_errors == 1)
        assert "put state" in pub.last_put_error


SUBSCRIBER = textwrap.dedent("""
    import json, sys, time, zenoh
    ep, key, want = sys.argv[1], sys.argv[2], set(sys.argv[3].split(","))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    s = zenoh.open(conf)
    seen = {}
    def cb(sample):
        d = json.loads(sample.payload.to_bytes())
        seen.setdefault(str(sample.key_expr).rsplit("/", 1)[1], d["type"])
    sub = s.declare_subscriber(key, cb)
    print("READY", flush=True)
    deadline = time.monotonic() + 8.0
    while time.monotonic() < deadline and not want <= set(seen):
        time.sleep(0.01)
    print(json.dumps(seen), flush=True)
    sub.undeclare()
    s.close()
""")


def test_subprocess_subscriber_receives_state_control_events():
    with publisher() as (pub, ep):
        assert pub.wait_ready(3.0)
        env = dict(os.environ, RUST_LOG="off")
        proc = subprocess.Popen(
            [sys.executable, "-c", SUBSCRIBER, ep, f"repc/{VID}/**", "state,control,events"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        try:
            assert proc.stdout.readline().strip() == "READY"
            deadline = time.monotonic() + 8.0
            while proc.poll() is None and time.monotonic() < deadline:
                t = time.monotonic()
                pub.publish_state(state(t))
                pub.publish_control(control(t))
                pub.publish_event(event(t))
                time.sleep(0.02)
            out, err = proc.communicate(timeout=5.0)
            assert proc.returncode == 0, err
            seen = json.loads(out.strip().splitlines()[-1])
            assert seen == {"state": "state", "control": "control", "events": "event"}, seen
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=5.0)


def test_congestion_control_is_drop_on_every_publisher():
    """Introspect the declared publishers: DROP (never BLOCK), express."""
    pub = TelemetryPublisher(TelemetrySettings(vehicle_id=VID, listen_endpoints=()), start=False)
    session, pubs, entities = pub._open()
    try:
        assert set(pubs) == {"state", "control", "tube", "db", "events"}
        for p in pubs.values():
            assert p.congestion_control == zenoh.CongestionControl.DROP
    finally:
        for e in reversed(entities):
            e.undeclare()
        session.close()
        pub.close(timeout_s=1.0)


def test_client_mode_through_an_in_test_router():
    from .zhelp import loopback_config

    rport = free_port()
    router = zenoh.open(loopback_config(listen=[f"tcp/127.0.0.1:{rport}"], mode="router"))
    try:
        ep = f"tcp/127.0.0.1:{rport}"
        s = TelemetrySettings(vehicle_id=VID, mode="client", listen_endpoints=(),
                              connect_endpoints=(ep,))
        pub = TelemetryPublisher(s)
        try:
            assert pub.wait_ready(5.0) and pub.state == UP
            client = zenoh.open(loopback_config(connect=[ep], mode="client"))
            try:
                col = Collector()
                sub = client.declare_subscriber(f"repc/{VID}/events", col)
                try:
                    assert publish_until(pub.publish_event, event, col, lambda it: len(it) >= 1)
                    assert schema.parse(col.items[0][1])["type"] == "event"
                finally:
                    sub.undeclare()
            finally:
                client.close()
        finally:
            assert pub.close(timeout_s=3.0)
    finally:
        router.close()


def test_tls_fragment_is_passed_through_to_the_zenoh_config():
    tls = ("transport/link/tls/root_ca_certificate", '"/etc/repc/ca.pem"')
    conf = build_zenoh_config(TelemetrySettings(vehicle_id=VID, json5_overrides=(tls,)))
    assert json.loads(conf.get_json("transport/link/tls/root_ca_certificate")) == \
        "/etc/repc/ca.pem"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("mode")) == "peer"
