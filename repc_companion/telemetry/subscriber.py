"""Zenoh consumer of one vehicle's telemetry (the monitor's transport).

:class:`TelemetrySubscriber` opens a session (peer mode connecting to the daemon's loopback
endpoint by default, multicast scouting off like the daemon; client mode for a daemon on
another host), subscribes ``repc/<id>/**``, watches the ``alive`` liveliness token (with
history: a token declared before we started is reported too) and queries ``db/snapshot``
and ``events/recent`` on request. Nothing is parsed here: every callback appends a small
tuple to a thread-safe queue, which the consumer drains (:meth:`drain`) and folds
(``repc_companion.monitor.view``).

Queue items (``t_rx`` is ``time.monotonic()`` at arrival):

- ``("sample", channel, payload_bytes, t_rx)`` for ``state``, ``control``, ``tube``, ``db``,
  ``events`` (and any other key under the vehicle: channel is the key's tail);
- ``("alive", True | False, t_rx)``: liveliness token put / delete (the daemon went away);
- ``("snapshot", payload_bytes | None, error_text | None, t_rx)``: a ``db/snapshot`` answer;
- ``("recent_events", payload_bytes | None, error_text | None, t_rx)``: an ``events/recent``
  answer (the daemon's last events: what a monitor that joined late missed).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Sequence

import zenoh

from .keys import vehicle_keys
from .publisher import build_zenoh_config
from .settings import TelemetrySettings

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def _first_line(exc: Exception) -> str:
    """The gist of a zenoh error (its first line, without the Rust source location)."""
    text = str(exc).strip().strip("'\"") or repr(exc)
    return text.splitlines()[0].split("  at /")[0].strip().strip("'\"")


class SubscriberError(RuntimeError):
    """The session could not be opened (one line: why)."""


class TelemetrySubscriber:
    """Subscribes to ``repc/<vehicle_id>/**`` and the ``alive`` token.

    Parameters
    ----------
    vehicle_id : str
    connect : sequence of str
        Zenoh locators of the daemon (or a router), e.g. ``tcp/192.168.1.10:7447``.
    mode : "peer" or "client"
    json5_overrides : (path, json5) pairs inserted last (TLS, ...).
    max_items : int
        Bound of the queue (oldest dropped, counted in ``dropped``).
    """

    def __init__(self, vehicle_id: str, *, connect: Sequence[str] = (DEFAULT_ENDPOINT,),
                 mode: str = "peer", json5_overrides: Sequence[tuple[str, str]] = (),
                 max_items: int = 20000):
        self.keys = vehicle_keys(vehicle_id)
        self.settings = TelemetrySettings(
            vehicle_id=vehicle_id, mode=mode, listen_endpoints=(),
            connect_endpoints=tuple(connect), multicast_scouting=False,
            json5_overrides=tuple(json5_overrides))
        self._prefix = f"repc/{vehicle_id}/"
        self._items: collections.deque = collections.deque(maxlen=max_items)
        self._lock = threading.Lock()
        self._session = None
        self._entities: list = []
        self.received = 0
        self.dropped = 0

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> TelemetrySubscriber:
        """Open the session and declare the subscribers; SubscriberError says why not."""
        try:
            conf = build_zenoh_config(self.settings)
            self._session = zenoh.open(conf)
        except Exception as exc:
            raise SubscriberError(f"cannot open a Zenoh session ({self.settings.mode} mode, "
                                  f"connect {list(self.settings.connect_endpoints)}): "
                                  f"{_first_line(exc)}") from None
        try:
            s = self._session
            self._entities.append(s.declare_subscriber(self.keys.all_publications,
                                                       self._on_sample))
            self._entities.append(s.liveliness().declare_subscriber(
                self.keys.alive, self._on_alive, history=True))
        except Exception as exc:
            self.close()
            raise SubscriberError(f"cannot subscribe to {self.keys.all_publications}: "
                                  f"{exc}") from None
        return self

    def close(self) -> None:
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:
                pass
        self._entities.clear()
        if self._session is not None:
            try:
                self._session.close()
            except Exception:
                pass
            self._session = None

    def __enter__(self) -> TelemetrySubscriber:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ callbacks
    def _push(self, item: tuple) -> None:
        with self._lock:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(item)
            self.received += 1

    def _on_sample(self, sample) -> None:
        try:
            key = str(sample.key_expr)
            if key == self.keys.alive:
                return
            self._push(("sample", key.removeprefix(self._prefix), sample.payload.to_bytes(),
                        time.monotonic()))
        except Exception:   # a callback must never raise into zenoh
            pass

    def _on_alive(self, sample) -> None:
        try:
            self._push(("alive", sample.kind == zenoh.SampleKind.PUT, time.monotonic()))
        except Exception:
            pass

    # ------------------------------------------------------------------ consumer side
    def drain(self) -> list[tuple]:
        """Everything received since the last call, in arrival order."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items

    def _query(self, key: str, kind: str, timeout_s: float) -> tuple:
        payload, err = None, "no reply"
        try:
            for reply in self._session.get(key, timeout=timeout_s):
                if reply.ok is not None:
                    payload, err = reply.ok.payload.to_bytes(), None
                    break
                err = reply.err.payload.to_bytes().decode("utf-8", "replace")
        except Exception as exc:
            err = f"query failed: {exc}"
        item = (kind, payload, err, time.monotonic())
        self._push(item)
        return item

    def _query_async(self, key: str, kind: str, timeout_s: float) -> threading.Thread:
        t = threading.Thread(target=self._query, args=(key, kind, timeout_s),
                             name=f"repc-monitor-{kind}", daemon=True)
        t.start()
        return t

    def query_snapshot(self, timeout_s: float = 2.0) -> tuple:
        """Ask ``db/snapshot`` once (blocks up to ``timeout_s``); the queue item it also
        pushes: ``("snapshot", payload | None, error | None, t_rx)``."""
        return self._query(self.keys.db_snapshot, "snapshot", timeout_s)

    def query_snapshot_async(self, timeout_s: float = 2.0) -> threading.Thread:
        """:meth:`query_snapshot` on a daemon thread (the answer arrives in the queue)."""
        return self._query_async(self.keys.db_snapshot, "snapshot", timeout_s)

    def query_events(self, timeout_s: float = 2.0) -> tuple:
        """Ask ``events/recent`` once (the daemon's last events, for a monitor that joined
        late); pushes and returns ``("recent_events", payload | None, error | None, t_rx)``."""
        return self._query(self.keys.events_recent, "recent_events", timeout_s)

    def query_events_async(self, timeout_s: float = 2.0) -> threading.Thread:
        """:meth:`query_events` on a daemon thread (the answer arrives in the queue)."""
        return self._query_async(self.keys.events_recent, "recent_events", timeout_s)
