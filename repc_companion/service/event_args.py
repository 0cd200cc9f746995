"""What a pure reporter (``noise_events``, ``storage_events``) asks the daemon to publish:
the arguments of one event (kind, message, severity, data)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class EventArgs:
    """One event for the daemon's publisher (telemetry ``events`` and the flight log)."""

    kind: str
    message: str
    severity: str
    data: dict
