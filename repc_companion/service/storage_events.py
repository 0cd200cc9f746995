"""Storage failures as events (pure): the flight log's writes and the experience database's
saves run in background threads and count their failures (a full SD card, an I/O error, a
read-only remount); the operator hears of them through an event, not only at shutdown.

:class:`FailureReports` turns a failure counter into events: one when it first grows, then,
while it keeps growing, at most one every ``min_interval_s`` with the number of failures
since the previous report, and one when it has stopped growing for ``min_interval_s`` after
a report (``recovered``).
"""

from __future__ import annotations

from .event_args import EventArgs


class FailureReports:
    """``kind``: the event kind (e.g. "log_error"); ``what``: what fails, for the message
    ("flight log /var/log/.../flight.mcap")."""

    def __init__(self, kind: str, what: str, min_interval_s: float = 30.0):
        self.kind = kind
        self.what = what
        self.min_interval_s = float(min_interval_s)
        self._reported = 0               # the count at the last report
        self._seen = 0                   # the count at the last update
        self._t_report = float("-inf")
        self._t_growth = float("-inf")   # when the count last grew
        self._failing = False

    def update(self, t_s: float, count: int, last_error: str) -> EventArgs | None:
        """The failure ``count`` now (it only grows) and the newest error's text."""
        if count > self._seen:
            self._seen, self._t_growth = count, t_s
        new = self._seen - self._reported
        if new > 0 and (not self._failing or t_s - self._t_report >= self.min_interval_s):
            first = not self._failing
            self._failing, self._reported, self._t_report = True, self._seen, t_s
            more = "" if first else f" ({new} more failures since the last report)"
            return EventArgs(self.kind, f"{self.what}: {last_error}{more}", "warning",
                                {"failures": self._seen, "new": new, "error": last_error})
        if self._failing and new == 0 and t_s - self._t_growth >= self.min_interval_s:
            self._failing = False
            return EventArgs(self.kind, f"{self.what}: no failure for "
                                f"{self.min_interval_s:g} s", "info",
                                {"failures": self._seen, "new": 0, "recovered": True})
        return None
