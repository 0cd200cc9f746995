"""Zenoh key expressions of one vehicle (DESIGN.md section 5). Pure.

``repc/<vehicle_id>/{state,control,tube,db,events}`` (publications), ``repc/<vehicle_id>/db/
snapshot`` and ``repc/<vehicle_id>/events/recent`` (queryables), ``repc/<vehicle_id>/alive``
(liveliness token). The same strings are
the MCAP topics of the flight log (plus ``repc/<plant>/truth`` and ``plant_events`` from
the plant, under the plant's vehicle name).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "repc"
CHANNELS = ("state", "control", "tube", "db", "events")
_VEHICLE_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(frozen=True, slots=True)
class VehicleKeys:
    """All key expressions of one vehicle."""

    vehicle_id: str
    state: str
    control: str
    tube: str
    db: str
    events: str
    db_snapshot: str
    events_recent: str
    alive: str
    truth: str

    def channel(self, name: str) -> str:
        """Key of a publication channel by name (one of :data:`CHANNELS`, or "truth")."""
        if name not in (*CHANNELS, "truth"):
            raise ValueError(f"unknown telemetry channel {name!r}")
        return getattr(self, name)

    @property
    def all_publications(self) -> str:
        """Selector matching every key of this vehicle (for subscribers)."""
        return f"{PREFIX}/{self.vehicle_id}/**"


def split_topic(topic: str) -> tuple[str, str] | None:
    """(vehicle id, channel) of a ``repc/<vehicle_id>/<channel>`` key or MCAP topic (any
    channel name: also the plant's ``truth``, ``plant_events``); None for anything else."""
    parts = topic.split("/")
    if len(parts) != 3 or parts[0] != PREFIX:
        return None
    return parts[1], parts[2]


def vehicle_keys(vehicle_id: str) -> VehicleKeys:
    """Keys for ``vehicle_id`` (letters, digits, ``_ . -``; no ``/``, ``*``, ``$``, ``?``)."""
    if not isinstance(vehicle_id, str) or not _VEHICLE_ID.match(vehicle_id):
        raise ValueError(
            f"vehicle_id {vehicle_id!r} must be non-empty letters, digits, '_', '.', '-'"
        )
    base = f"{PREFIX}/{vehicle_id}"
    return VehicleKeys(
        vehicle_id=vehicle_id,
        state=f"{base}/state",
        control=f"{base}/control",
        tube=f"{base}/tube",
        db=f"{base}/db",
        events=f"{base}/events",
        db_snapshot=f"{base}/db/snapshot",
        events_recent=f"{base}/events/recent",
        alive=f"{base}/alive",
        truth=f"{base}/truth",
    )
