"""Flight log: JSON-encoded MCAP channels written off the control loop.

:class:`FlightLog` writes topics ``repc/<vehicle_id>/{state,control,tube,db,events}`` (the
same repc.v1 payloads as Zenoh) from a background thread fed by a bounded queue (oldest
dropped and counted when full), so the loop never waits on the disk. Each message's
``log_time`` is the payload's ``t_s`` in nanoseconds (the daemon's clock; simulated time in
lockstep SITL), falling back to wall-clock time when there is none. :func:`read_channels`
reads a log back; :func:`merge_logs` merges other MCAP files (e.g. the plant's
``repc/<vehicle_id>/truth``, on the same time base) into one log ordered by log time.
"""

from __future__ import annotations

import collections
import heapq
import json
import math
import os
import threading
import time
from collections.abc import Iterable, Mapping, Sequence

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from .drain import drain
from .keys import CHANNELS, vehicle_keys
from .schema import SCHEMA, to_json_bytes

LIBRARY = "repc-companion"
_JSON_SCHEMA = json.dumps({"type": "object", "properties": {"schema": {"const": SCHEMA}}})


def _log_time_ns(payload: Mapping) -> int:
    t = payload.get("t_s") if isinstance(payload, Mapping) else None
    if isinstance(t, (int, float)) and math.isfinite(t) and t >= 0:
        return round(t * 1e9)
    return time.time_ns()


class FlightLog:
    """MCAP flight log with a background writer.

    Parameters
    ----------
    path : path
        Output file (created/truncated now, so a bad path fails at start-up, not in flight).
    vehicle_id : str
    queue_size : int
        Bound of the write queue.
    compression : "zstd", "lz4" or "none"
    start : bool
        Start the writer thread now (default); otherwise :meth:`start` (tests).
    """

    def __init__(self, path, vehicle_id: str = "vehicle1", *, queue_size: int = 8192,
                 compression: str = "zstd", start: bool = True):
        self.path = os.fspath(path)
        self.keys = vehicle_keys(vehicle_id)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._fh = open(self.path, "wb")  # closed by the writer thread
        self._writer = Writer(self._fh, compression=comp)
        self._writer.start(profile="", library=LIBRARY)
        self._schema_id = self._writer.register_schema(
            name=SCHEMA, encoding="jsonschema", data=_JSON_SCHEMA.encode())
        self._channels: dict[str, int] = {}
        for ch in CHANNELS:
            self._channel_id(self.keys.channel(ch))
        self._seq: dict[int, int] = collections.defaultdict(int)
        self._queue: collections.deque = collections.deque()
        self._qmax = int(queue_size)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self.gate = None  # an object with wait(): called before each item (QuietWindow)
        self.enqueued = 0
        self.written = 0
        self.dropped = 0
        self.errors = 0
        self.last_error = ""
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="repc-flightlog", daemon=True)
        self._started = False
        if start:
            self.start()

    def start(self) -> None:
        """Start the writer thread. Idempotent."""
        if not self._started:
            self._started = True
            self._thread.start()

    def _channel_id(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._writer.register_channel(topic=topic, message_encoding="json",
                                                schema_id=self._schema_id)
            self._channels[topic] = cid
        return cid

    # ------------------------------------------------------------------ loop side

    def write(self, channel: str, payload: Mapping) -> bool:
        """Queue ``payload`` for channel ``channel`` ("state", "control", "tube", "db",
        "events"). Never blocks or raises; False when refused (closed) or on a bad channel."""
        try:
            topic = self.keys.channel(channel)
        except ValueError:
            self.errors += 1
            return False
        return self.write_topic(topic, payload)

    def write_topic(self, topic: str, payload: Mapping) -> bool:
        """Queue ``payload`` on an arbitrary topic (registered on first use)."""
        if self._stop:
            self.dropped += 1
            return False
        with self._lock:
            if len(self._queue) >= self._qmax:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append((topic, payload))
            self.enqueued += 1
        if not self._wake.is_set():
            self._wake.set()
        return True

    def status(self) -> dict:
        return {"path": self.path, "enqueued": self.enqueued, "written": self.written,
                "dropped": self.dropped, "errors": self.errors, "last_error": self.last_error,
                "queued": len(self._queue)}

    def close(self, timeout_s: float = 5.0) -> bool:
        """Write what is queued, finish the MCAP summary, close the file (bounded)."""
        if self._closed:
            return True
        self._stop = True
        self._wake.set()
        self.start()  # a never-started log still gets its summary written
        self._thread.join(timeout_s)
        self._closed = not self._thread.is_alive()
        return self._closed

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        try:
            while True:
                self._wake.wait(0.5)
                self._wake.clear()
                self._flush()
                if self._stop:
                    self._flush()
                    break
        finally:
            try:
                self._writer.finish()
            except Exception as e:
                self.errors += 1
                self.last_error = f"finish: {e!r}"
            self._fh.close()

    def _flush(self) -> None:
        for topic, payload in drain(self._queue, self._lock, self):
            try:
                cid = self._channel_id(topic)
                t = _log_time_ns(payload)
                self._writer.add_message(cid, log_time=t, data=to_json_bytes(payload),
                                         publish_time=t, sequence=self._seq[cid])
                self._seq[cid] += 1
                self.written += 1
            except Exception as e:
                self.errors += 1
                self.last_error = f"write {topic}: {e!r}"


def read_channels(path, topics: Iterable[str] | None = None) -> dict[str, list[dict]]:
    """All JSON messages of an MCAP file by topic, in log-time order."""
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(
                topics=list(topics) if topics is not None else None, log_time_order=True):
            if channel.message_encoding != "json":
                continue
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def read_metadata(path) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a file, ``{name: {key: value}}`` (later names win)."""
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def _iter_file(path, topics, rename: Mapping[str, str]):
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=topics,
                                                             log_time_order=True):
            topic = rename.get(channel.topic, channel.topic)
            yield message.log_time, message.publish_time, schema, channel, topic, message.data


def merge_logs(out_path, in_paths: Iterable, topics: Iterable[str] | None = None,
               compression: str = "zstd",
               renames: Sequence[Mapping[str, str] | None] | None = None,
               metadata: Mapping[str, Mapping[str, str]] | None = None) -> dict[str, int]:
    """Merge MCAP files (e.g. the daemon's log and the plant's truth log) into ``out_path``.

    Messages of all inputs are interleaved by log time; channels with the same (output)
    topic, encoding and schema are joined. ``topics`` selects input topics (before
    renaming). ``renames`` is one ``{input topic: output topic}`` mapping (or None) per input,
    e.g. ``[None, {"repc/v1/events": "repc/v1/sim_events"}]`` to keep the plant's events
    apart from the daemon's. ``metadata`` (``{name: {key: str}}``) is written as MCAP
    metadata records (e.g. the flight's settings, read back by :func:`read_metadata`).
    ``out_path`` must not be one of the inputs. Returns the message count per output topic.
    """
    in_paths = [os.fspath(p) for p in in_paths]
    out_path = os.fspath(out_path)
    if any(os.path.abspath(p) == os.path.abspath(out_path) for p in in_paths):
        raise ValueError("merge_logs: out_path must differ from the inputs")
    renames = list(renames) if renames is not None else [None] * len(in_paths)
    if len(renames) != len(in_paths):
        raise ValueError("merge_logs: need one renames entry per input")
    sel = list(topics) if topics is not None else None
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[compression]
    counts: dict[str, int] = {}
    schemas: dict[tuple, int] = {}
    channels: dict[tuple, int] = {}
    seq: dict[int, int] = collections.defaultdict(int)
    with open(out_path, "wb") as fh:
        w = Writer(fh, compression=comp)
        w.start(profile="", library=LIBRARY)
        streams = [_iter_file(p, sel, r or {}) for p, r in zip(in_paths, renames)]
        for log_time, pub_time, schema, channel, topic, data in heapq.merge(
                *streams, key=lambda r: r[0]):
            sid = 0
            if schema is not None:
                skey = (schema.name, schema.encoding, schema.data)
                sid = schemas.get(skey) or w.register_schema(
                    name=schema.name, encoding=schema.encoding, data=schema.data)
                schemas[skey] = sid
            ckey = (topic, channel.message_encoding, sid)
            cid = channels.get(ckey)
            if cid is None:
                cid = w.register_channel(topic=topic, message_encoding=channel.message_encoding,
                                         schema_id=sid, metadata=dict(channel.metadata))
                channels[ckey] = cid
            w.add_message(cid, log_time=log_time, data=data, publish_time=pub_time,
                          sequence=seq[cid])
            seq[cid] += 1
            counts[topic] = counts.get(topic, 0) + 1
        for name, data in (metadata or {}).items():
            w.add_metadata(str(name), {str(k): str(v) for k, v in data.items()})
        w.finish()
    return counts
