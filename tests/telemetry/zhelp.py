"""Test helpers: free loopback ports and a second Zenoh session that always gets closed."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time

import zenoh


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_config(connect=(), listen=(), mode="peer") -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


class Collector:
    """Thread-safe list of (key, payload bytes) with a bounded wait."""

    def __init__(self):
        self.items: list[tuple[str, bytes]] = []
        self.kinds: list[str] = []
        self.cond = threading.Condition()

    def __call__(self, sample):
        with self.cond:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.kinds.append(str(sample.kind))
            self.cond.notify_all()

    def wait(self, pred, timeout_s=3.0) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not pred(self.items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)
            return True

    def keys(self):
        with self.cond:
            return [k for k, _ in self.items]


@contextlib.contextmanager
def peer_session(endpoint: str):
    """A second peer session connected to ``endpoint``; closed on exit."""
    s = zenoh.open(loopback_config(connect=[endpoint]))
    try:
        yield s
    finally:
        s.close()


def wait_until(pred, timeout_s=3.0, step_s=0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return pred()
