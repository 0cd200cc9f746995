"""First-order low-pass filter on the learner output (paper sect. 2.4, after L1 control)."""

from __future__ import annotations

import math

import numpy as np


def lowpass_coefficient(cutoff_hz: float, dt_s: float) -> float:
    """Discrete smoothing factor ``a = 1 - exp(-2 pi f_c dt)`` of the first-order filter.

    It is the exact zero-order-hold discretization of ``tau y_dot = x - y`` with
    ``tau = 1 / (2 pi f_c)``.
    """
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


class LowPassFilter:
    """``y_k = y_{k-1} + a (x_k - y_{k-1})`` element-wise, state shape (p,), starting at 0.

    Parameters
    ----------
    size : int
        p, the number of filtered channels.
    cutoff_hz, dt_s : float
        Cutoff frequency (Hz) and sample period (s); ``cutoff_hz < 1 / (2 dt_s)`` (Nyquist).
    """

    def __init__(self, size: int, cutoff_hz: float, dt_s: float) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < 0.5 / dt_s):
            raise ValueError(
                f"adaptation.lowpass_cutoff_hz must be in (0, {0.5 / dt_s:g}) (Nyquist at "
                f"dt_s={dt_s:g}), got {cutoff_hz!r}"
            )
        self.a = lowpass_coefficient(cutoff_hz, dt_s)
        self.y = np.zeros(size)

    def step(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample ``x`` (p,) (must be finite) and return the output (p,) (a view)."""
        self.y += self.a * (x - self.y)
        return self.y

    def peek(self, x: np.ndarray) -> np.ndarray:
        """The output :meth:`step` would give for ``x`` (p,), a new array; the state is kept
        (a look-ahead: :meth:`load` it if the step is taken)."""
        return self.y + self.a * (x - self.y)

    def load(self, y: np.ndarray) -> None:
        """Take ``y`` (p,) (from :meth:`peek`) as the state: that step was taken."""
        self.y[:] = y

    def reset(self) -> None:
        self.y[:] = 0.0
