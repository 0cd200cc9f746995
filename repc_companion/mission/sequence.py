"""Chaining missions in time: :class:`Sequence` and :func:`with_takeoff`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from repc_companion.mission._numeric import clip
from repc_companion.mission._validate import Checker, normalize
from repc_companion.mission.base import STATE_DIM, Mission
from repc_companion.mission.hover import Hover
from repc_companion.mission.legs import takeoff

#: Largest position jump allowed between a segment's end and the next one's start, m.
JOIN_TOLERANCE_M = 1e-6


@dataclass(frozen=True)
class Sequence(Mission):
    """Segments flown one after the other (each starts when the previous one ends).

    Each segment must start where the previous one ends (within ``JOIN_TOLERANCE_M``); all
    missions start and end at rest, so position and velocity are continuous at the joins.
    Laps are numbered across segments (a takeoff has no laps: lap_index is -1 during it).
    The yaw is the active segment's.
    """

    segments: tuple[Mission, ...]

    def __post_init__(self) -> None:
        c = Checker(type(self).__name__)
        segs = self.segments
        if isinstance(segs, Mission) or not isinstance(segs, list | tuple) or not segs:
            raise c.fail("segments", f"must be a non-empty list of missions, got {segs!r}")
        for i, seg in enumerate(segs):
            if not isinstance(seg, Mission):
                raise c.fail(f"segments[{i}]", f"must be a mission, got {seg!r}")
        for i in range(1, len(segs)):
            end, start = segs[i - 1].end_ned_m, segs[i].start_ned_m
            gap = float(np.linalg.norm(start - end))
            if gap > JOIN_TOLERANCE_M:
                raise c.fail(
                    f"segments[{i}]",
                    f"must start where segments[{i - 1}] ends {end.tolist()} (gap {gap:.6g} m), "
                    f"got start {start.tolist()}",
                )
        offsets = np.concatenate([[0.0], np.cumsum([s.duration_s for s in segs])])
        normalize(
            self,
            segments=tuple(segs),
            _offsets_s=offsets,
            _lap_starts_s=np.concatenate(
                [s._lap_starts_s + off for s, off in zip(segs, offsets[:-1])]
            ),
        )

    @property
    def duration_s(self) -> float:
        return float(self._offsets_s[-1])

    @property
    def segment_starts_s(self) -> np.ndarray:
        """Mission time at which each segment starts, s: ndarray (len(segments),) (a copy).

        E.g. the end of a takeoff + hover prefix is ``segment_starts_s[-1]``.
        """
        return self._offsets_s[:-1].copy()

    def _active(self, t_s: np.ndarray) -> np.ndarray:
        idx = np.searchsorted(self._offsets_s, t_s, side="right") - 1
        return clip(idx, 0, len(self.segments) - 1)

    def _sample(self, t_s: np.ndarray) -> np.ndarray:
        out = np.empty((t_s.shape[0], STATE_DIM))
        active = self._active(t_s)
        for i in np.unique(active):
            mask = active == i
            out[mask] = self.segments[i]._sample(
                clip(t_s[mask] - self._offsets_s[i], 0.0, self.segments[i].duration_s)
            )
        return out

    def yaw_rad(self, t_s: float | np.ndarray) -> float | np.ndarray:
        t = np.asarray(t_s, dtype=float)
        self._require_finite(t)
        tt = np.atleast_1d(clip(t, 0.0, self.duration_s)).ravel()
        active = self._active(tt)
        yaw = np.empty(tt.shape[0])
        for i in np.unique(active):       # the segment's own yaw (a nested Sequence has no
            mask = active == i            # heading_rad of its own: with_takeoff of one)
            seg = self.segments[i]
            yaw[mask] = seg.yaw_rad(clip(tt[mask] - self._offsets_s[i], 0.0, seg.duration_s))
        return float(yaw[0]) if t.ndim == 0 else yaw.reshape(t.shape)

    def shifted(self, offset_ned_m) -> Sequence:
        return Sequence(tuple(s.shifted(offset_ned_m) for s in self.segments))


def with_takeoff(
    mission: Mission,
    climb_speed_m_s: float,
    *,
    from_ned_m=None,
    accel_m_s2: float = 0.5,
    hover_s: float = 1.0,
) -> Sequence:
    """``mission`` preceded by a climb to its start (see :func:`takeoff`) and, when
    ``hover_s`` > 0, a hover of ``hover_s`` there."""
    hover_s = Checker("with_takeoff").non_negative("hover_s", hover_s)
    start = tuple(float(x) for x in mission.start_ned_m)
    climb = takeoff(
        start, climb_speed_m_s, from_ned_m=from_ned_m, accel_m_s2=accel_m_s2,
        heading_rad=mission.yaw_rad(0.0),
    )  # fmt: skip
    hold = [Hover(start, hover_s, mission.yaw_rad(0.0))] if hover_s > 0.0 else []
    return Sequence((climb, *hold, mission))
