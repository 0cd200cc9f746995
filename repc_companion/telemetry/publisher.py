"""Zenoh telemetry publisher: never blocks and never raises in the control loop.

``publish_*`` only appends the (already built, see :mod:`.schema`) payload dict to a bounded
queue (oldest dropped and counted when full) and sets a wake-up flag: a few microseconds.
A background thread opens the Zenoh session (so a slow or failing ``zenoh.open`` never delays
the daemon either), declares the publishers (congestion control DROP, express), the
liveliness token ``alive`` and the ``db/snapshot`` and ``events/recent`` queryables, then
encodes and puts. ``events/recent`` answers the last ``events_history`` events, so a monitor
that joins late (or reconnects) catches up on what it missed.

If the session cannot be opened (bad endpoint, router down in client mode, bad json5
fragment) the publisher degrades to a counting no-op; :meth:`TelemetryPublisher.status`
carries the error so the daemon can raise an event. ``tube`` is rate limited
(``tube_max_hz``), ``db`` is sent only when its ``revision`` changes.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Mapping

import zenoh

from .drain import drain
from .keys import CHANNELS, vehicle_keys
from .schema import event_message, events_recent_message, to_json_bytes
from .settings import TelemetrySettings, zenoh_config_fragments

STARTING, UP, DEGRADED, DISABLED, CLOSED = "starting", "up", "degraded", "disabled", "closed"


def build_zenoh_config(settings: TelemetrySettings) -> zenoh.Config:
    """``zenoh.Config`` from the settings; a bad fragment raises ValueError naming it."""
    conf = zenoh.Config()
    for path, value in zenoh_config_fragments(settings):
        try:
            conf.insert_json5(path, value)
        except Exception as e:
            raise ValueError(f"zenoh config {path!r} = {value!r}: {_zenoh_reason(e)}") from e
    return conf


def _zenoh_reason(exc: Exception) -> str:
    """The reason in zenoh's error text (its ``= ...`` line; the text holds the lines as
    ``\\n`` escapes), else its first line."""
    lines = str(exc).replace("\\n", "\n").splitlines() or [type(exc).__name__]
    said = next((ln.strip()[1:].strip() for ln in lines if ln.strip().startswith("= ")), None)
    return said.split('", location')[0] if said else lines[0]


class TelemetryPublisher:
    """Publishes ``repc/<vehicle_id>/{state,control,tube,db,events}`` over Zenoh.

    Parameters
    ----------
    settings : TelemetrySettings
    clock : callable
        Monotonic seconds, used for the tube rate limit.
    start : bool
        Start the background thread now (default). Otherwise call :meth:`start`.
    """

    def __init__(self, settings: TelemetrySettings, *, clock: Callable[[], float] = time.monotonic,
                 start: bool = True):
        self.settings = settings
        self.keys = vehicle_keys(settings.vehicle_id)
        self._clock = clock
        self._queue: collections.deque = collections.deque()
        self._qmax = settings.queue_size
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._ready = threading.Event()
        self._stop = False
        self.gate = None  # an object with wait(): called before each item (QuietWindow)
        self._state = DISABLED if not settings.enabled else STARTING
        self._error = ""
        self._snapshot: Mapping | None = None
        self._recent_events: collections.deque = collections.deque(
            maxlen=settings.events_history)
        self._tube_period = 1.0 / settings.tube_max_hz if settings.tube_max_hz > 0 else 0.0
        self._last_tube = -float("inf")
        self._last_db_revision: object = object()
        self.enqueued = dict.fromkeys(CHANNELS, 0)
        self.published = dict.fromkeys(CHANNELS, 0)
        self.dropped = dict.fromkeys(CHANNELS, 0)  # queue overflow (oldest) or degraded
        self.rate_limited = 0  # tube calls skipped by the rate limit
        self.unchanged_db = 0  # db calls skipped (same revision)
        self.put_errors = 0
        self.publish_errors = 0  # exceptions inside publish_* (bad payload); never raised
        self.snapshot_queries = 0
        self.events_queries = 0
        self.last_put_error = ""
        self._degraded_reported = False
        self._thread: threading.Thread | None = None
        if not settings.enabled:
            self._ready.set()
        elif start:
            self.start()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Start the background thread (opens the session). Idempotent."""
        if self._thread is None and self.settings.enabled:
            self._thread = threading.Thread(target=self._run, name="repc-telemetry",
                                            daemon=True)
            self._thread.start()

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until the session is up or the publisher degraded; True when up."""
        self._ready.wait(timeout_s)
        return self._state == UP

    @property
    def state(self) -> str:
        """"starting", "up", "degraded", "disabled" or "closed"."""
        return self._state

    @property
    def error(self) -> str:
        """Why the publisher degraded ("" when it did not)."""
        return self._error

    def status(self) -> dict:
        """Snapshot of state, error and counters (for an event or the state channel)."""
        return {
            "state": self._state,
            "error": self._error,
            "queued": len(self._queue),
            "enqueued": dict(self.enqueued),
            "published": dict(self.published),
            "dropped": dict(self.dropped),
            "rate_limited": self.rate_limited,
            "unchanged_db": self.unchanged_db,
            "put_errors": self.put_errors,
            "last_put_error": self.last_put_error,
            "publish_errors": self.publish_errors,
            "snapshot_queries": self.snapshot_queries,
            "events_queries": self.events_queries,
        }

    def degraded_event(self, t_s: float) -> dict | None:
        """Once, after the publisher degraded: an ``events`` payload describing why (for the
        flight log and the supervisor). None otherwise."""
        if self._state != DEGRADED or self._degraded_reported:
            return None
        self._degraded_reported = True
        return event_message(t_s, kind="telemetry_degraded", severity="warning",
                             message=self._error, data={"mode": self.settings.mode})

    def close(self, timeout_s: float | None = None) -> bool:
        """Flush what is queued, undeclare, close the session; bounded by ``timeout_s``
        (default ``settings.close_timeout_s``). True when the thread finished in time."""
        self._stop = True
        self._wake.set()
        t = self._thread
        ok = True
        if t is not None:
            t.join(self.settings.close_timeout_s if timeout_s is None else timeout_s)
            ok = not t.is_alive()
        self._state = CLOSED
        return ok

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ loop-side API

    def _enqueue(self, channel: str, payload: Mapping) -> bool:
        try:
            state = self._state
            if state != UP and state != STARTING:
                self.dropped[channel] += 1
                return False
            with self._lock:
                if len(self._queue) >= self._qmax:
                    old_channel, _ = self._queue.popleft()
                    self.dropped[old_channel] += 1
                self._queue.append((channel, payload))
                self.enqueued[channel] += 1
            if not self._wake.is_set():
                self._wake.set()
            return True
        except Exception:  # never into the control loop
            self.publish_errors += 1
            return False

    def publish_state(self, payload: Mapping) -> bool:
        """Queue a ``state`` payload (:func:`.schema.state_message`). True if queued."""
        return self._enqueue("state", payload)

    def publish_control(self, payload: Mapping) -> bool:
        """Queue a ``control`` payload (:func:`.schema.control_message`)."""
        return self._enqueue("control", payload)

    def publish_tube(self, payload: Mapping) -> bool:
        """Queue a ``tube`` payload unless one was queued less than 1/tube_max_hz ago."""
        now = self._clock()
        if now - self._last_tube < self._tube_period:
            self.rate_limited += 1
            return False
        self._last_tube = now
        return self._enqueue("tube", payload)

    def publish_db(self, payload: Mapping) -> bool:
        """Queue a ``db`` payload when its ``revision`` differs from the last one queued."""
        try:
            rev = payload.get("revision")
        except Exception:
            self.publish_errors += 1
            return False
        if rev == self._last_db_revision:
            self.unchanged_db += 1
            return False
        self._last_db_revision = rev
        return self._enqueue("db", payload)

    def publish_event(self, payload: Mapping) -> bool:
        """Queue an ``events`` payload (:func:`.schema.event_message`) and keep it for the
        ``events/recent`` queryable (by reference: do not mutate it afterwards)."""
        with self._lock:
            self._recent_events.append(payload)
        return self._enqueue("events", payload)

    def set_db_snapshot(self, payload: Mapping) -> None:
        """Set what the ``db/snapshot`` queryable answers (a ``db_snapshot`` payload).

        Stored by reference: pass a fresh dict, do not mutate it afterwards.
        """
        self._snapshot = payload

    # ------------------------------------------------------------------ background thread

    def _on_query(self, query) -> None:
        self.snapshot_queries += 1
        snap = self._snapshot
        try:
            if snap is None:
                query.reply_err(b'{"error":"no snapshot yet"}')
            else:
                query.reply(self.keys.db_snapshot, to_json_bytes(snap))
        except Exception as e:
            self._error = self._error or f"snapshot reply: {e!r}"

    def _on_events_query(self, query) -> None:
        self.events_queries += 1
        with self._lock:
            events = list(self._recent_events)
        try:
            query.reply(self.keys.events_recent, to_json_bytes(events_recent_message(events)))
        except Exception as e:
            self._error = self._error or f"events reply: {e!r}"

    def _open(self):
        s = self.settings
        session = zenoh.open(build_zenoh_config(s))
        entities = []
        try:
            pubs = {}
            for ch in CHANNELS:
                pubs[ch] = session.declare_publisher(
                    self.keys.channel(ch),
                    congestion_control=zenoh.CongestionControl.DROP,
                    express=s.express,
                    priority=zenoh.Priority.DATA,
                )
                entities.append(pubs[ch])
            entities.append(session.declare_queryable(self.keys.db_snapshot, self._on_query))
            entities.append(session.declare_queryable(self.keys.events_recent,
                                                      self._on_events_query))
            entities.append(session.liveliness().declare_token(self.keys.alive))
        except Exception:
            session.close()
            raise
        return session, pubs, entities

    def _drain_degraded(self) -> None:
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
        for ch, _ in items:
            self.dropped[ch] += 1

    def _run(self) -> None:
        try:
            session, pubs, entities = self._open()
        except Exception as e:
            self._error = f"zenoh open failed: {e}"
            self._state = DEGRADED
            self._drain_degraded()
            self._ready.set()
            return
        if self._stop:  # closed while opening
            self._state = CLOSED
        else:
            self._state = UP
        self._ready.set()
        try:
            while True:
                self._wake.wait(0.5)
                self._wake.clear()
                self._flush(pubs)
                if self._stop:
                    break
        finally:
            for ent in reversed(entities):
                try:
                    ent.undeclare()
                except Exception as e:
                    self._error = self._error or f"undeclare: {e!r}"
            try:
                session.close()
            except Exception as e:
                self._error = self._error or f"session close: {e!r}"

    def _flush(self, pubs) -> None:
        for channel, payload in drain(self._queue, self._lock, self):
            try:
                pubs[channel].put(to_json_bytes(payload))
                self.published[channel] += 1
            except Exception as e:
                self.put_errors += 1
                self.last_put_error = f"put {channel}: {e!r}"
