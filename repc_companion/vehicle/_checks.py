"""Construction-time validation helpers (ValueError naming the setting and the value)."""

from __future__ import annotations

import math


def require_finite(name: str, value: object) -> None:
    """Raise ValueError unless ``value`` is a finite real number (bool excluded)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")


def require_positive(name: str, value: object) -> None:
    """Raise ValueError unless ``value`` is a finite number > 0."""
    require_finite(name, value)
    if value <= 0.0:  # type: ignore[operator]
        raise ValueError(f"{name} must be > 0, got {value!r}")
