"""Bounded timing statistics for the control loop (no allocation per sample)."""

from __future__ import annotations

import numpy as np


class Ring:
    """The last ``size`` samples of a float series, with percentiles and totals."""

    def __init__(self, size: int = 60000):
        self._buf = np.zeros(size)
        self._n = 0
        self.count = 0
        self.max = 0.0

    def add(self, value: float) -> None:
        self._buf[self._n % self._buf.shape[0]] = value
        self._n += 1
        self.count += 1
        if value > self.max:
            self.max = value

    def values(self) -> np.ndarray:
        return self._buf[: min(self._n, self._buf.shape[0])]

    def pct(self, q: float) -> float | None:
        v = self.values()
        return float(np.percentile(v, q)) if v.size else None

    def summary(self) -> dict:
        def r(x):
            return None if x is None else round(x, 2)
        return {"p50": r(self.pct(50)), "p99": r(self.pct(99)), "max": r(self.max),
                "count": self.count}
