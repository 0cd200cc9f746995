"""Flight log: JSON-encoded MCAP channels written off the control loop.

:class:`FlightLog` writes topics ``repc/<vehicle_id>/{state,control,tube,db,events}`` (the
same repc.v1 payloads as Zenoh) from a background thread fed by a bounded queue (oldest
dropped and counted when full), so the loop never waits on the disk. Each message's
``log_time`` is the payload's ``t_s`` in nanoseconds (the daemon's clock; simulated time in
lockstep SITL), falling back to wall-clock time when there is none.

A crash must not take the flight's log with it (a power loss or a SIGKILL is when the log
is needed most). The writer closes its chunk and hands it to the kernel at least every
``flush_period_s`` and fsyncs every ``fsync_period_s``, so a crash loses at most that much;
:class:`LogFile` reads a file the writer never finished (no summary, a torn last record)
record by record up to the last complete chunk, and says that it was cut short.
:func:`read_channels` reads a log back; :func:`merge_logs` merges other MCAP files (e.g. the
plant's ``repc/<vehicle_id>/truth``, on the same time base) into one log ordered by log time.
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

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from .drain import drain
from .keys import CHANNELS, vehicle_keys
from .schema import SCHEMA, to_json_bytes

LIBRARY = "repc-companion"
#: MCAP metadata record of the flight's settings, ``{"config": <settings as JSON>}``: the
#: daemon writes it into its own log, ``demo --log`` into the merged one.
FLIGHT_METADATA = "repc.flight"
_JSON_SCHEMA = json.dumps({"type": "object", "properties": {"schema": {"const": SCHEMA}}})


def _log_time_ns(payload: Mapping) -> int:
    t = payload.get("t_s") if isinstance(payload, Mapping) else None
    if isinstance(t, (int, float)) and math.isfinite(t) and t >= 0:
        return round(t * 1e9)
    return time.time_ns()


def _add_metadata(writer: Writer, metadata: Mapping[str, Mapping[str, str]] | None) -> None:
    for name, data in (metadata or {}).items():
        writer.add_metadata(str(name), {str(k): str(v) for k, v in data.items()})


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
    flush_period_s : float
        The open chunk is closed and written to the file at least this often (s) while
        messages come: what a crash of the process can lose.
    fsync_period_s : float
        The file is fsynced at least this often (s; 0: at every flush): what a power loss
        can lose. Both happen on the writer thread.
    start : bool
        Start the writer thread now (default); otherwise :meth:`start` (tests).
    metadata : mapping, optional
        MCAP metadata records ``{name: {key: str}}`` written first (e.g. the flight's
        settings, :data:`FLIGHT_METADATA`), so a log cut short still has them.
    """

    def __init__(self, path, vehicle_id: str = "vehicle1", *, queue_size: int = 8192,
                 compression: str = "zstd", flush_period_s: float = 1.0,
                 fsync_period_s: float = 5.0, start: bool = True,
                 metadata: Mapping[str, Mapping[str, str]] | None = None):
        for name, v in (("flush_period_s", flush_period_s), ("fsync_period_s", fsync_period_s)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"FlightLog {name}: must be a finite number >= 0, got {v!r}")
        self.flush_period_s = float(flush_period_s)
        self.fsync_period_s = float(fsync_period_s)
        self.flushes = 0
        self.fsyncs = 0
        self.flushed = 0      # messages written out to the file (a crash now keeps them)
        self.path = os.fspath(path)
        self.keys = vehicle_keys(vehicle_id)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._fh = open(self.path, "wb")  # closed by the writer thread
        self._writer = Writer(self._fh, compression=comp)
        self._writer.start(profile="", library=LIBRARY)
        self._schema_id = self._writer.register_schema(
            name=SCHEMA, encoding="jsonschema", data=_JSON_SCHEMA.encode())
        _add_metadata(self._writer, metadata)
        self._channels: dict[str, int] = {}
        for ch in CHANNELS:
            self._channel_id(self.keys.channel(ch))
        self._seq: dict[int, int] = collections.defaultdict(int)
        self._queue: collections.deque = collections.deque()
        self.queue_size = int(queue_size)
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
            if len(self._queue) >= self.queue_size:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append((topic, payload))
            self.enqueued += 1
        if not self._wake.is_set():
            self._wake.set()
        return True

    def status(self) -> dict:
        return {"path": self.path, "enqueued": self.enqueued, "written": self.written,
                "flushed": self.flushed,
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
        t_flush = t_sync = time.monotonic()
        unflushed = unsynced = False
        try:
            while True:
                self._wake.wait(min(0.5, self.flush_period_s or 0.5))
                self._wake.clear()
                n = self.written
                self._flush()
                if self._stop:
                    self._flush()
                    break
                unflushed = unflushed or self.written != n
                now = time.monotonic()
                if unflushed and now - t_flush >= self.flush_period_s:
                    self._checkpoint(sync=False)
                    t_flush, unflushed, unsynced = now, False, True
                if unsynced and now - t_sync >= self.fsync_period_s:
                    self._checkpoint(sync=True)
                    t_sync, unsynced = now, False
        finally:
            try:
                self._writer.finish()
            except Exception as e:
                self.errors += 1
                self.last_error = f"finish: {e!r}"
            try:
                self._fh.close()
            except OSError as e:  # what was buffered could not be written (a full disk)
                self.errors += 1
                self.last_error = f"close: {e!r}"

    def _checkpoint(self, sync: bool) -> None:
        """Close the open chunk and write it out (``sync``: fsync the file instead)."""
        try:
            if sync:
                os.fsync(self._fh.fileno())
                self.fsyncs += 1
            else:
                n = self.written
                self._writer.flush()
                self.flushes += 1
                self.flushed = n
        except Exception as e:  # a full or failing disk: counted, the flight goes on
            self.errors += 1
            self.last_error = f"{'fsync' if sync else 'flush'}: {e!r}"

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


class LogFile:
    """An MCAP file opened for reading, finished or not.

    A finished file (its summary readable) is read through its index, streamed. One the
    writer never finished (a crash, a power loss: no summary, a torn last record) is read
    record by record, with chunk CRCs checked, up to the first incomplete or corrupt record;
    what was read is kept (in log-time order) and :attr:`truncated` is True, :attr:`stop`
    says what ended the read. A finished file whose messages do not all read through the
    index (a damaged chunk: bit rot, a bad SD card) is read chunk by chunk instead, CRCs
    checked, the unreadable chunks skipped and counted in :attr:`damaged`. Opening raises
    what ``open`` raises (a missing file) and ``ValueError`` for a file without a single MCAP
    record (not an MCAP file at all).

    Attributes
    ----------
    truncated : bool
        The file has no footer: its writer did not finish it.
    stop : str
        Why the record-by-record read ended ("" when it reached the end of a finished file).
    damaged : str
        For a finished file read chunk by chunk: how many chunks could not be read and why
        ("" otherwise; set by the first :meth:`messages` that needed it).
    metadata : dict
        The metadata records, ``{name: {key: value}}`` (later names win).
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self.truncated = False
        self.stop = ""
        self.damaged = ""
        self._recovered: list[tuple] | None = None
        self._summary = None
        with open(self.path, "rb") as f:
            try:
                reader = make_reader(f)
                self._summary = reader.get_summary()
                finished = self._summary is not None
                self.metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            except Exception:
                finished = False
            if not finished:
                f.seek(0)
                self._read_records(f)

    def _read_records(self, f) -> None:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        messages: list[tuple] = []
        self.metadata = {}
        footer = False
        try:
            for rec in StreamReader(f, validate_crcs=True,
                                    record_size_limit=1 << 30).records:
                if isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is not None:
                        messages.append((schemas.get(ch.schema_id), ch, rec))
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    footer = True
        except Exception as e:  # EndOfFile, a CRC or decompression error: the torn end
            why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            if not messages and not channels:
                raise ValueError(f"no MCAP records ({why})") from None
            self.stop = why
        self.truncated = not footer
        messages.sort(key=lambda m: m[2].log_time)   # stable: file order among equal times
        self._recovered = messages

    def topics(self) -> list[str]:
        """The channels' topics (a finished file: from its summary, nothing read)."""
        if self._recovered is None:
            chans = self._summary.channels.values()
        else:
            chans = {m[1].id: m[1] for m in self._recovered}.values()
        return sorted({c.topic for c in chans})

    def time_span_s(self) -> tuple[float, float] | None:
        """(first, last) log time of its messages in s; None when it has none."""
        if self._recovered is not None:
            if not self._recovered:
                return None
            return self._recovered[0][2].log_time * 1e-9, self._recovered[-1][2].log_time * 1e-9
        st = self._summary.statistics
        if st is None or not st.message_count:
            return None
        return st.message_start_time * 1e-9, st.message_end_time * 1e-9

    @property
    def recovered_messages(self) -> int | None:
        """Messages read from an unfinished file (None: the file is finished)."""
        return None if self._recovered is None else len(self._recovered)

    def messages(self, topics: Iterable[str] | None = None):
        """(schema, channel, message) of ``topics`` (all when None) in log-time order."""
        sel = list(topics) if topics is not None else None
        if self._recovered is None:
            try:
                return iter(list(self._stream(sel)))
            except Exception as e:   # a CRC, decompression or record error in a chunk
                self._salvage(e)
        return iter([m for m in self._recovered if sel is None or m[1].topic in sel])

    def _stream(self, sel):
        with open(self.path, "rb") as f:
            yield from make_reader(f, validate_crcs=True).iter_messages(topics=sel,
                                                                         log_time_order=True)

    def _salvage(self, why: Exception) -> None:
        """Every chunk of the summary's index on its own, CRC checked; those that do not
        read are skipped and counted (:attr:`damaged`)."""
        summary, messages, bad = self._summary, [], 0
        with open(self.path, "rb") as f:
            for index in summary.chunk_indexes:
                try:
                    f.seek(index.chunk_start_offset)
                    stream = ReadDataStream(f)
                    if stream.read1() != Opcode.CHUNK:
                        raise ValueError("no chunk at its index offset")
                    stream.read8()
                    records = breakup_chunk(Chunk.read(stream), validate_crc=True)
                except Exception:
                    bad += 1
                    continue
                for rec in records:
                    ch = summary.channels.get(rec.channel_id) if isinstance(rec, Message) \
                        else None
                    if ch is not None:
                        messages.append((summary.schemas.get(ch.schema_id), ch, rec))
        messages.sort(key=lambda m: m[2].log_time)   # stable: file order among equal times
        self._recovered = messages
        reason = f"{type(why).__name__}: {why}".splitlines()[0]
        self.damaged = (f"{bad} of {len(summary.chunk_indexes)} chunks unreadable ({reason})"
                        if bad else f"its index does not read ({reason}); read chunk by chunk")

    def describe(self) -> str:
        """One line for an unfinished or damaged file ("" for a finished, sound one)."""
        if self.damaged:
            return (f"{self.path}: damaged: {self.damaged}; {len(self._recovered)} messages "
                    f"read")
        if not self.truncated:
            return ""
        n = self.recovered_messages or 0
        last = self._recovered[-1][2].log_time * 1e-9 if self._recovered else None
        upto = f", up to t = {last:.2f} s" if last is not None else ""
        return (f"{self.path}: not finished by its writer (still being written, or it crashed); "
                f"{n} messages read{upto}" + (f" (stopped at {self.stop})" if self.stop else ""))


def json_channels(log: LogFile, topics: Iterable[str] | None = None) -> dict[str, list[dict]]:
    """The JSON messages of ``log`` by topic, in log-time order."""
    out: dict[str, list[dict]] = {}
    for _schema, channel, message in log.messages(topics):
        if channel.message_encoding != "json":
            continue
        out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def read_channels(path, topics: Iterable[str] | None = None) -> dict[str, list[dict]]:
    """All JSON messages of an MCAP file by topic, in log-time order (an unfinished file:
    what :class:`LogFile` recovers)."""
    return json_channels(LogFile(path), topics)


def read_metadata(path) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a file, ``{name: {key: value}}`` (later names win)."""
    return LogFile(path).metadata


def _iter_file(path, topics, rename: Mapping[str, str]):
    for schema, channel, message in LogFile(path).messages(topics):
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
        _add_metadata(w, metadata)
        w.finish()
    return counts
