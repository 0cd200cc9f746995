"""A separate-process Zenoh consumer of the daemon's telemetry (issue 5 acceptance).

    python tests/service/zenoh_subscriber.py --connect tcp/127.0.0.1:7447 --vehicle sitl1 \
        [--timeout 120]

Opens a session in peer mode connecting to the daemon's listen endpoint (multicast scouting
off, the product's connect retry), subscribes ``repc/<id>/**``, queries
``repc/<id>/db/snapshot`` and ``repc/<id>/events/recent`` every 0.2 s (keeping the last
answers), watches the ``alive`` liveliness token, and on SIGTERM/SIGINT or the timeout
prints one JSON object: message counts per channel, the snapshot's size/revision,
liveliness puts/deletes, the event kinds seen live and those of the last ``events/recent``
answer.
"""

from __future__ import annotations

import argparse
import collections
import json
import signal
import sys
import threading
import time

import zenoh

from repc_companion.telemetry.settings import CONNECT_RETRY


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--vehicle", required=True)
    p.add_argument("--timeout", type=float, default=120.0)
    a = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("connect/retry", CONNECT_RETRY)
    prefix = f"repc/{a.vehicle}/"
    counts: collections.Counter = collections.Counter()
    bad = collections.Counter()
    event_kinds: list[str] = []
    alive = collections.Counter()
    lock = threading.Lock()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = json.loads(sample.payload.to_bytes())
        except ValueError:
            with lock:
                bad[key] += 1
            return
        ch = key.removeprefix(prefix)
        with lock:
            if msg.get("schema") != "repc.v1" or msg.get("type") not in (ch, "event"):
                bad[ch] += 1
            counts[ch] += 1
            if ch == "events":
                event_kinds.append(msg.get("kind"))

    def on_alive(sample) -> None:
        with lock:
            alive[str(sample.kind).rsplit(".", 1)[-1].lower()] += 1

    snapshot = None
    recent_kinds: list[str] = []
    queries = errors = 0
    t_end = time.monotonic() + a.timeout
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(prefix + "**", on_sample)
        lsub = session.liveliness().declare_subscriber(prefix + "alive", on_alive, history=True)
        while not stop.is_set() and time.monotonic() < t_end:
            # Query all along: the last answer reflects the grown database.
            queries += 1
            for reply in session.get(prefix + "db/snapshot", timeout=1.0):
                if reply.ok is not None:
                    msg = json.loads(reply.ok.payload.to_bytes())
                    if msg.get("type") == "db_snapshot":
                        snapshot = {"size": msg.get("size"), "revision": msg.get("revision"),
                                    "entries": len(msg.get("entries") or []),
                                    "layout": msg.get("layout") is not None}
                else:
                    errors += 1
            for reply in session.get(prefix + "events/recent", timeout=1.0):
                if reply.ok is not None:
                    msg = json.loads(reply.ok.payload.to_bytes())
                    if msg.get("type") == "events_recent" and msg["events"]:
                        recent_kinds = [e.get("kind") for e in msg["events"]]
            stop.wait(0.2)
        sub.undeclare()
        lsub.undeclare()
    with lock:
        out = {"counts": dict(counts), "bad": dict(bad), "snapshot": snapshot,
               "snapshot_queries": queries, "snapshot_errors": errors,
               "alive": dict(alive), "event_kinds": event_kinds,
               "recent_kinds": recent_kinds}
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
