"""Ground-truth log: MCAP file, one JSON-encoded channel ``repc/<vehicle_id>/truth``, one message
per control period (schema in docs/sim.md; the JSON Schema is stored in the file), plus a
``repc/<vehicle_id>/events`` channel (mode changes, failsafes, arming) as {"t_s", "text"}.
Log and publish times are the simulated time in nanoseconds, so logs are reproducible.
"""

from __future__ import annotations

import json
import pathlib
from typing import BinaryIO

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

TRUTH_SCHEMA = {
    "type": "object",
    "title": "repc_sim.truth",
    "required": ["t_s", "pos_ned_m", "vel_ned_m_s", "q_wxyz"],
    "properties": {
        "t_s": {"type": "number", "description": "simulated time, s"},
        "pos_ned_m": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        "vel_ned_m_s": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        "q_wxyz": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
    },
}
_ENCODER = json.JSONEncoder(separators=(",", ":"), check_circular=False)
EVENT_SCHEMA = {"type": "object", "title": "repc_sim.event", "required": ["t_s", "text"]}


def truth_topic(vehicle_id: str) -> str:
    """Channel name of the truth stream."""
    return f"repc/{vehicle_id}/truth"


class TruthLogWriter:
    """Append-only MCAP writer; call :meth:`close` (or use as a context manager) to finish."""

    def __init__(self, path: str | pathlib.Path, vehicle_id: str):
        self.path = pathlib.Path(path)
        self._f: BinaryIO = open(self.path, "wb")
        self._w = Writer(self._f, compression=CompressionType.LZ4)
        self._w.start(profile="", library="repc_sim")
        sid = self._w.register_schema(
            "repc_sim.truth", "jsonschema", json.dumps(TRUTH_SCHEMA).encode()
        )
        eid = self._w.register_schema(
            "repc_sim.event", "jsonschema", json.dumps(EVENT_SCHEMA).encode()
        )
        self._truth = self._w.register_channel(truth_topic(vehicle_id), "json", sid)
        self._events = self._w.register_channel(f"repc/{vehicle_id}/events", "json", eid)
        self.count = 0
        self._closed = False

    def write(self, record: dict) -> None:
        """Write one truth record (must hold "t_s")."""
        ns = round(record["t_s"] * 1e9)
        self._w.add_message(self._truth, ns, _ENCODER.encode(record).encode(), ns)
        self.count += 1

    def event(self, t_s: float, text: str) -> None:
        """Write one event."""
        ns = round(t_s * 1e9)
        self._w.add_message(self._events, ns, json.dumps({"t_s": t_s, "text": text}).encode(), ns)

    def close(self) -> None:
        """Finish the MCAP summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        self._f.close()

    def __enter__(self) -> TruthLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _read_channel(path: str | pathlib.Path, suffix: str) -> list[dict]:
    """JSON records of every channel whose topic ends with ``suffix``, in log-time order."""
    out = []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic.endswith(suffix):
                out.append(json.loads(message.data))
    return out


def read_truth(path: str | pathlib.Path) -> list[dict]:
    """All truth records of a log, in time order (any vehicle's ``repc/*/truth`` channel)."""
    return _read_channel(path, "/truth")


def read_events(path: str | pathlib.Path) -> list[dict]:
    """All event records ({"t_s", "text"}) of a log."""
    return _read_channel(path, "/events")
