"""Construction-time validation for missions.

Every bad setting raises :class:`SettingError` (a ``ValueError``) whose message names the
owner, the field and the bad value, e.g. ``"WaypointLaps.peak_speed_m_s: must be > 0, got -1"``.
The dict factory re-raises with its own path (``"mission.peak_speed_m_s: ..."``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class SettingError(ValueError):
    """A bad mission setting: ``owner.field: reason``."""

    def __init__(self, owner: str, field: str, reason: str) -> None:
        self.owner = owner
        self.field = field
        self.reason = reason
        super().__init__(f"{owner}.{field}: {reason}" if field else f"{owner}: {reason}")


class Checker:
    """Validators bound to one owner name (the class or the dict path)."""

    def __init__(self, owner: str) -> None:
        self.owner = owner

    def fail(self, field: str, reason: str) -> SettingError:
        return SettingError(self.owner, field, reason)

    def finite(self, field: str, value: object) -> float:
        bad = isinstance(value, bool) or not isinstance(
            value, int | float | np.integer | np.floating)
        if not bad:
            try:
                v = float(value)
            except OverflowError:      # an integer beyond float's range
                v = math.inf
            bad = not math.isfinite(v)
        if bad:
            text = repr(value)
            if len(text) > 40:
                text = text[:20] + "..." + text[-8:]
            raise self.fail(field, f"must be a finite number, got {text}")
        return v

    def positive(self, field: str, value: object) -> float:
        v = self.finite(field, value)
        if v <= 0.0:
            raise self.fail(field, f"must be > 0, got {value!r}")
        return v

    def non_negative(self, field: str, value: object) -> float:
        v = self.finite(field, value)
        if v < 0.0:
            raise self.fail(field, f"must be >= 0, got {value!r}")
        return v

    def count(self, field: str, value: object, minimum: int = 1) -> int:
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
            raise self.fail(field, f"must be an integer >= {minimum}, got {value!r}")
        return int(value)

    def vec3(self, field: str, value: object) -> tuple[float, float, float]:
        if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
            raise self.fail(field, f"must be 3 finite numbers [north, east, down], got {value!r}")
        items = list(np.asarray(value).ravel()) if isinstance(value, np.ndarray) else list(value)
        if len(items) != 3:
            raise self.fail(field, f"must be 3 finite numbers [north, east, down], got {value!r}")
        try:
            x, y, z = (self.finite(field, v) for v in items)
        except SettingError:
            raise self.fail(
                field, f"must be 3 finite numbers [north, east, down], got {value!r}"
            ) from None
        return (x, y, z)

    def choice(self, field: str, value: object, options: tuple[str, ...]) -> str:
        if value not in options:
            raise self.fail(field, f"must be one of {list(options)}, got {value!r}")
        return str(value)


def normalize(obj: object, **values: object) -> None:
    """Store normalized field values on a frozen dataclass instance (from ``__post_init__``)."""
    for name, value in values.items():
        object.__setattr__(obj, name, value)
