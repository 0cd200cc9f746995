"""Missions from plain dicts (what YAML gives) and back.

``{"type": "waypoint_laps", "a_ned_m": [0, 0, -1.5], ...}``; types: ``hover``, ``leg``,
``waypoint_laps``, ``circle``, ``figure_eight``, ``sequence`` (``"segments": [...]``), and the
input-only ``takeoff`` (``to_ned_m`` optional inside a sequence: defaults to the next segment's
start; ``from_ned_m``, ``climb_speed_m_s``, ``accel_m_s2``, ``heading_rad``). Errors name the
path, the field and the bad value: ``"mission.peak_speed_m_s: must be > 0, got -1"``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from repc_companion.mission._validate import Checker, SettingError
from repc_companion.mission.base import Mission
from repc_companion.mission.circle import Circle
from repc_companion.mission.figure_eight import FigureEight
from repc_companion.mission.hover import Hover
from repc_companion.mission.legs import Leg, WaypointLaps, takeoff
from repc_companion.mission.sequence import Sequence

MISSION_TYPES: dict[str, type[Mission]] = {
    "hover": Hover,
    "leg": Leg,
    "waypoint_laps": WaypointLaps,
    "circle": Circle,
    "figure_eight": FigureEight,
    "sequence": Sequence,
}
_TAKEOFF_FIELDS = ("to_ned_m", "climb_speed_m_s", "from_ned_m", "accel_m_s2", "heading_rad")
_TAKEOFF_REQUIRED = ("climb_speed_m_s",)


def _rebased(path: str, err: SettingError) -> SettingError:
    return SettingError(path, err.field, err.reason)


def _check_keys(
    c: Checker, d: Mapping[str, Any], kind: str, allowed: tuple[str, ...], required: tuple[str, ...]
) -> None:
    for key in d:
        if key != "type" and key not in allowed:
            raise c.fail(str(key), f"unknown field for type {kind!r} (allowed: {list(allowed)})")
    for key in required:
        if key not in d:
            raise c.fail(key, f"missing (required for type {kind!r})")


def _takeoff(path: str, d: Mapping[str, Any], next_start=None) -> Mission:
    c = Checker(path)
    required = _TAKEOFF_REQUIRED + (() if next_start is not None else ("to_ned_m",))
    _check_keys(c, d, "takeoff", _TAKEOFF_FIELDS, required)
    kwargs = {k: d[k] for k in _TAKEOFF_FIELDS[2:] if k in d}
    to = d.get("to_ned_m", next_start)
    try:
        return takeoff(to, d["climb_speed_m_s"], **kwargs)
    except SettingError as err:
        raise _rebased(path, err) from None


def _sequence(path: str, d: Mapping[str, Any]) -> Mission:
    c = Checker(path)
    _check_keys(c, d, "sequence", ("segments",), ("segments",))
    raw = d["segments"]
    if not isinstance(raw, list | tuple) or not raw:
        raise c.fail("segments", f"must be a non-empty list of missions, got {raw!r}")
    built: list[Mission | None] = [None] * len(raw)
    # Build back to front so a takeoff without ``to_ned_m`` can climb to the next start.
    for i in range(len(raw) - 1, -1, -1):
        sub, item = f"{path}.segments[{i}]", raw[i]
        nxt = built[i + 1].start_ned_m.tolist() if i + 1 < len(raw) else None
        if isinstance(item, Mapping) and item.get("type") == "takeoff":
            built[i] = _takeoff(sub, item, nxt)
        else:
            built[i] = mission_from_dict(item, path=sub)
    try:
        return Sequence(tuple(built))  # type: ignore[arg-type]
    except SettingError as err:
        raise _rebased(path, err) from None


def mission_from_dict(d: Mapping[str, Any], *, path: str = "mission") -> Mission:
    """Build and validate a mission from a plain dict; ValueError names ``path.field``."""
    c = Checker(path)
    if not isinstance(d, Mapping):
        owner, _, field = path.rpartition(".")
        reason = f"must be a mapping with a 'type', got {d!r}"
        raise SettingError(owner, field, reason) if owner else SettingError(path, "", reason)
    kind = d.get("type")
    if kind == "takeoff":
        return _takeoff(path, d)
    if kind == "sequence":
        return _sequence(path, d)
    if not isinstance(kind, str) or kind not in MISSION_TYPES:
        options = [*MISSION_TYPES, "takeoff"]
        raise c.fail("type", f"must be one of {options}, got {kind!r}")
    cls = MISSION_TYPES[kind]
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    allowed = tuple(f.name for f in fields)
    required = tuple(
        f.name
        for f in fields
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    )
    _check_keys(c, d, kind, allowed, required)
    try:
        return cls(**{k: v for k, v in d.items() if k != "type"})
    except SettingError as err:
        raise _rebased(path, err) from None


def mission_to_dict(mission: Mission) -> dict[str, Any]:
    """The plain dict of ``mission`` (lists for vectors); ``mission_from_dict`` inverts it."""
    kind = next((k for k, v in MISSION_TYPES.items() if type(mission) is v), None)
    if kind is None:
        raise ValueError(f"mission: unsupported type {type(mission).__name__}")
    if isinstance(mission, Sequence):
        return {"type": kind, "segments": [mission_to_dict(s) for s in mission.segments]}
    out: dict[str, Any] = {"type": kind}
    for f in dataclasses.fields(mission):  # type: ignore[arg-type]
        value = getattr(mission, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out
