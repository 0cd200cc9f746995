"""The ``noise_source`` events: where the belief propagation's V comes from, reported when it
changes (pure; the daemon publishes what :meth:`NoiseSourceEvents.update` returns).

A source whose reports stutter around ``link.vo_max_age_s`` would flip V between the source
and the autopilot several times a second. So after an event the next one waits at least
``min_interval_s`` (simulated or autopilot time); it then reports the source of that moment
and how many changes happened since the last event. Telemetry ``state`` carries every
cycle's source (``meas_noise_source``), events only the changes worth a line in a log.
"""

from __future__ import annotations

from .event_args import EventArgs


class NoiseSourceEvents:
    """See module docstring. ``component_id``, ``max_age_s``: ``link.vo_component_id`` and
    ``link.vo_max_age_s`` (for the messages)."""

    def __init__(self, component_id: int, max_age_s: float, min_interval_s: float = 1.0):
        self.component_id = int(component_id)
        self.max_age_s = float(max_age_s)
        self.min_interval_s = float(min_interval_s)
        self._reported: str | None = None   # the source of the last event (None: none yet)
        self._previous: str | None = None   # the previous cycle's source
        self._changes = 0                   # changes since the last event
        self._t_event_s = float("-inf")

    def update(self, source: str, message: str, t_s: float) -> EventArgs | None:
        """This cycle's V source ("vo" or "autopilot"), the source's message ("ODOMETRY",
        ...) and the time (s): the event to publish, or None."""
        if source != self._previous:
            if self._previous is not None:
                self._changes += 1
            self._previous = source
        if source == self._reported:
            return None
        if self._reported is None and source != "vo":
            self._reported = source          # the start: autopilot until a source is seen
            return None
        if t_s - self._t_event_s < self.min_interval_s:
            return None
        changes, self._changes = self._changes, 0
        self._reported, self._t_event_s = source, t_s
        extra = f"; {changes} changes since the last report" if changes > 1 else ""
        if source == "vo":
            return EventArgs(
                "noise_source", f"measurement noise V from the position source's own {message} "
                f"(component {self.component_id}){extra}", "info",
                {"source": source, "message": message, "changes": changes})
        return EventArgs(
            "noise_source", "measurement noise V from the autopilot's covariance: the "
            f"position source sent no report for {self.max_age_s:g} s, or one without "
            f"covariance or quality{extra}",
            "warning", {"source": source, "changes": changes})
