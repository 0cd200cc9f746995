"""Small numeric helpers for the 100 Hz path."""

from __future__ import annotations

import numpy as np


def clip(x, lo, hi) -> np.ndarray:
    """``np.clip`` for float arrays without its per-call overhead (~10x faster on small arrays)."""
    return np.minimum(np.maximum(x, lo), hi)
