"""Loop-side telemetry cost on this machine (not a test):
``.venv/bin/python tests/telemetry/bench_publish.py``.

A 500 Hz "loop" builds a state payload, publishes state + control (session up, one
subscriber attached) and writes both to a FlightLog; prints the per-call distribution.
"""

import json
import socket
import tempfile
import time

import numpy as np
import zenoh

from repc_companion.telemetry import schema
from repc_companion.telemetry.mcap_log import FlightLog
from repc_companion.telemetry.publisher import TelemetryPublisher
from repc_companion.telemetry.settings import TelemetrySettings


def _port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(n=2000):
    ep = f"tcp/127.0.0.1:{_port()}"
    pub = TelemetryPublisher(TelemetrySettings(vehicle_id="bench", listen_endpoints=(ep,)))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    assert pub.wait_ready(5.0)
    received = [0]
    with tempfile.TemporaryDirectory() as d, zenoh.open(conf) as sub_session:
        sub = sub_session.declare_subscriber("repc/bench/**",
                                             lambda s: received.__setitem__(0, received[0] + 1))
        log = FlightLog(f"{d}/bench.mcap", "bench")
        time.sleep(0.3)
        pos, vel, cd = np.array([1.0, 2, 3]), np.zeros(3), np.full(6, 0.01)
        build, call, logc = [], [], []
        for i in range(n):
            t0 = time.perf_counter()
            p = schema.state_message(i * 0.002, pos_ned_m=pos, vel_ned_m_s=vel, cov_diag=cd,
                                     vo_quality_pct=80, q_wxyz=[1, 0, 0, 0])
            t1 = time.perf_counter()
            pub.publish_state(p)
            pub.publish_control(p)
            t2 = time.perf_counter()
            log.write("state", p)
            t3 = time.perf_counter()
            build.append(t1 - t0)
            call.append((t2 - t1) / 2)
            logc.append(t3 - t2)
            time.sleep(0.002)
        time.sleep(0.3)
        for name, a in (("state_message build", build), ("publish_* call", call),
                        ("FlightLog.write call", logc)):
            a = np.array(a) * 1e6
            print(f"{name}: p50 {np.percentile(a, 50):.1f} us, p99 {np.percentile(a, 99):.1f} us,"
                  f" max {a.max():.1f} us")
        print(f"received {received[0]} of {2 * n}; dropped {sum(pub.dropped.values())}")
        sub.undeclare()
        log.close()
    pub.close()


if __name__ == "__main__":
    main()
