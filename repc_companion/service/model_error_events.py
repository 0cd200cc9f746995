"""The ``process_noise_exceeded`` / ``process_noise_covered`` events: the vehicle's model error
N steps ahead against what the tube's process noise W expects (``ModelErrorMonitor``), reported
when it crosses (pure; the daemon publishes what :meth:`ModelErrorEvents.update` returns).

W is what the chance constraints rest on: a tube narrower than the model error promises more
than it keeps. The ratio is averaged over ``ModelErrorMonitor.window_s`` (10 s), so a gust does
not trip it; above ``warn_ratio`` (1.25) on any axis a warning names the axes and what to do,
below ``clear_ratio`` (1.0) on all axes an info event says W covers the flight again. Events
are at least ``min_interval_s`` apart. Telemetry ``control`` carries every cycle's ratio
(``model_error_ratio``), the daemon's summary the flight's largest.
"""

from __future__ import annotations

from .event_args import EventArgs

AXES = ("north", "east", "down")


class ModelErrorEvents:
    """See module docstring. ``horizon_s``: N dt, how far ahead the error is measured."""

    def __init__(self, horizon_s: float, warn_ratio: float = 1.25, clear_ratio: float = 1.0,
                 min_interval_s: float = 5.0):
        self.horizon_s = float(horizon_s)
        self.warn_ratio = float(warn_ratio)
        self.clear_ratio = float(clear_ratio)
        self.min_interval_s = float(min_interval_s)
        self.exceeded = False
        self._t_event_s = float("-inf")

    def update(self, ratio, t_s: float) -> EventArgs | None:
        """This cycle's ratio per axis ((3,) sequence, or None while the monitor warms up)
        and the time (s): the event to publish, or None."""
        if ratio is None or t_s - self._t_event_s < self.min_interval_s:
            return None
        worst = max(ratio)
        per_axis = ", ".join(f"{ax} {r:.2f}" for ax, r in zip(AXES, ratio))
        data = {"ratio": list(ratio)}
        if not self.exceeded and worst > self.warn_ratio:
            self.exceeded, self._t_event_s = True, t_s
            over = " and ".join(ax for ax, r in zip(AXES, ratio) if r > self.warn_ratio)
            return EventArgs(
                "process_noise_exceeded",
                f"the model errs {worst:.2f}x more {self.horizon_s:g} s ahead than the process "
                f"noise W expects on {over} (per axis {per_axis}): the tube is too narrow and the "
                "chance constraints promise more than they keep; measure W on this flight's "
                "log (repc-companion fit-process-noise) and raise "
                "controller.process_noise_accel_m_s2", "warning", data)
        if self.exceeded and worst < self.clear_ratio:
            self.exceeded, self._t_event_s = False, t_s
            return EventArgs("process_noise_covered",
                             f"W covers the model error again (per axis {per_axis})", "info",
                             data)
        return None
