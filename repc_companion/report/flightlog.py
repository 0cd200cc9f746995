"""One flight log read back for the report: the daemon's channels, the plant's truth (if
merged in), the flight settings (MCAP metadata written by ``demo --log``) and the velocity
limits. Any unreadable input raises :class:`LogError` with one line naming the path."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from repc_companion.telemetry.keys import split_topic
from repc_companion.telemetry.mcap_log import FLIGHT_METADATA
from repc_companion.telemetry.schema import SCHEMA

_DAEMON = ("state", "control", "tube", "db", "events")


class LogError(ValueError):
    """The log cannot be used (missing, not an MCAP, truncated, no daemon channels)."""


@dataclass
class Flight:
    """Messages of one flight by channel, each list in log-time order."""

    path: str
    vehicle_id: str | None = None
    state: list[dict] = field(default_factory=list)
    control: list[dict] = field(default_factory=list)
    tube: list[dict] = field(default_factory=list)
    db: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)          # daemon events (repc.v1)
    truth: list[dict] = field(default_factory=list)           # plant ground truth
    plant_events: list[dict] = field(default_factory=list)    # plant {"t_s", "text"}
    truth_topic: str | None = None
    config: dict | None = None                                # daemon settings (metadata)
    unfinished: str = ""    # the file was not finished by its writer (crash): what was read
    vel_max_m_s: np.ndarray | None = None
    vel_max_source: str = "unknown"

    @property
    def has_truth(self) -> bool:
        return bool(self.truth)

    @property
    def summary_event(self) -> dict | None:
        """The daemon's closing ``summary`` event data (its statistics), if logged."""
        for e in reversed(self.events):
            if e.get("kind") == "summary" and isinstance(e.get("data"), dict):
                return e["data"]
        return None


def _read(path: str) -> tuple[dict[str, list[dict]], dict[str, dict[str, str]], str]:
    """Channels, metadata and, for a file its writer never finished, the line saying so."""
    from repc_companion.telemetry.mcap_log import LogFile, json_channels

    log = LogFile(path)
    return json_channels(log), log.metadata, log.describe()


def load_flight(path, vel_max_m_s=None) -> Flight:
    """Read ``path``; ``vel_max_m_s`` (3,) overrides the limits found in its metadata."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise LogError(f"{path}: no such file")
    if not os.path.isfile(path):
        raise LogError(f"{path}: not a file")
    try:
        channels, meta, unfinished = _read(path)
    except Exception as exc:  # InvalidMagic, EndOfFile, decompression, bad JSON, ...
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise LogError(f"{path}: not a readable MCAP flight log ({why})") from None
    fl = Flight(path=path, unfinished=unfinished)
    for topic, msgs in channels.items():
        parsed = split_topic(topic)
        if parsed is None:
            continue
        vehicle_id, name = parsed
        if name == "truth":
            fl.truth, fl.truth_topic = msgs, topic
        elif name in ("plant_events", "sim_events"):
            fl.plant_events.extend(msgs)
        elif name in _DAEMON:
            daemon = [m for m in msgs if isinstance(m, dict) and m.get("schema") == SCHEMA]
            if name == "events":   # an unmerged plant log has its own {"t_s", "text"} events
                fl.plant_events.extend(m for m in msgs if isinstance(m, dict)
                                       and m.get("schema") != SCHEMA and "text" in m)
            if daemon:
                getattr(fl, name).extend(daemon)
                fl.vehicle_id = vehicle_id
    if not fl.state and not fl.control:
        raise LogError(f"{path}: no daemon state or control channel in this MCAP file")
    fl.plant_events.sort(key=lambda e: e.get("t_s") or 0.0)
    raw = meta.get(FLIGHT_METADATA, {}).get("config")
    if raw:
        try:
            fl.config = json.loads(raw)
        except ValueError:
            fl.config = None
    if vel_max_m_s is not None:
        fl.vel_max_m_s, fl.vel_max_source = np.asarray(vel_max_m_s, float), "--vel-max-m-s"
    else:
        try:
            v = np.asarray(fl.config["constraints"]["vel_max_m_s"], float)
            if v.shape == (3,):
                fl.vel_max_m_s, fl.vel_max_source = v, "the log's flight settings"
        except (TypeError, KeyError, ValueError):
            pass
    return fl
