"""The mission interface: a time-parameterized reference r(t) = [p_ned (3), v_ned (3)].

Conventions shared by every mission (DESIGN.md section 3: n = 6, NED, metres, seconds):

* ``t_s`` is the mission time; the mission starts at ``t_s = 0``.
* Before ``t_s = 0`` the reference is the start position with zero velocity; after
  ``duration_s`` it holds the end position with zero velocity (every mission starts and ends
  at rest, so this is continuous).
* ``lap_index(t_s)`` is the index of the lap being flown (0-based), or -1 before the first
  lap has started (e.g. during a takeoff segment, or for missions without laps such as
  :class:`~repc_companion.mission.Hover`). It is non-decreasing in time and stays at the last
  lap after the end.
* ``yaw_rad(t_s)`` is the yaw setpoint (rad, NED: 0 = north, positive towards east); it is
  the constant ``heading_rad`` unless a mission says otherwise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from repc_companion.mission._numeric import clip
from repc_companion.mission._validate import Checker

STATE_DIM = 6


class Mission:
    """Base of all missions (frozen dataclasses). Subclasses implement ``_sample``.

    Subclasses provide ``duration_s`` (s), ``heading_rad`` (rad), ``_lap_starts_s``
    (ndarray (laps,), the start time of each lap, set in ``__post_init__``) and list the
    fields holding NED positions in ``_POSITION_FIELDS`` (used by :meth:`shifted`).
    """

    _POSITION_FIELDS: tuple[str, ...] = ()
    duration_s: float
    heading_rad: float
    _lap_starts_s: np.ndarray

    # -- to implement -------------------------------------------------------------------------
    def _sample(self, t_s: np.ndarray) -> np.ndarray:
        """States at times ``t_s`` (K,), all within [0, duration_s]: ndarray (K, 6)."""
        raise NotImplementedError

    # -- public API ---------------------------------------------------------------------------
    def reference(self, t_s: float | np.ndarray) -> np.ndarray:
        """Reference state(s) [p_ned_m (3), v_ned_m_s (3)].

        Parameters
        ----------
        t_s : float or ndarray (K,)
            Mission time(s), s. Must be finite.

        Returns
        -------
        ndarray (6,) for a scalar time, (K, 6) for an array of times.
        """
        t = np.asarray(t_s, dtype=float)
        states = self._states(np.atleast_1d(t).ravel())
        return states[0] if t.ndim == 0 else states

    def horizon(self, t0_s: float, dt_s: float, n: int) -> np.ndarray:
        """References over a prediction horizon: row k-1 is r(t0_s + k dt_s), k = 1..n.

        Parameters
        ----------
        t0_s : float
            Current mission time, s.
        dt_s : float
            Step, s (> 0).
        n : int
            Horizon length (>= 1).

        Returns
        -------
        ndarray (n, 6)
        """
        if not math.isfinite(t0_s):
            raise ValueError(f"horizon.t0_s: must be finite, got {t0_s!r}")
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"horizon.dt_s: must be a finite number > 0, got {dt_s!r}")
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"horizon.n: must be an integer >= 1, got {n!r}")
        return self._clamped_states(t0_s + dt_s * np.arange(1, n + 1, dtype=float))

    def lap_index(self, t_s: float | np.ndarray) -> int | np.ndarray:
        """Index of the lap being flown at ``t_s`` (-1 before the first lap); int or (K,)."""
        t = np.asarray(t_s, dtype=float)
        self._require_finite(t)
        tc = clip(t, 0.0, self.duration_s)
        idx = np.searchsorted(self._lap_starts_s, tc, side="right") - 1
        return int(idx) if t.ndim == 0 else idx.astype(int)

    @property
    def n_laps(self) -> int:
        """Number of laps (0 for missions without laps)."""
        return int(self._lap_starts_s.shape[0])

    @property
    def lap_starts_s(self) -> np.ndarray:
        """Start time of each lap, s: ndarray (n_laps,) (a copy)."""
        return self._lap_starts_s.copy()

    def yaw_rad(self, t_s: float | np.ndarray) -> float | np.ndarray:
        """Yaw setpoint (rad) at ``t_s``: float or ndarray (K,). Constant ``heading_rad``."""
        t = np.asarray(t_s, dtype=float)
        self._require_finite(t)
        return float(self.heading_rad) if t.ndim == 0 else np.full(t.shape, self.heading_rad)

    @property
    def start_ned_m(self) -> np.ndarray:
        """Start position, NED m: ndarray (3,)."""
        return self.reference(0.0)[:3]

    @property
    def end_ned_m(self) -> np.ndarray:
        """End position, NED m: ndarray (3,)."""
        return self.reference(self.duration_s)[:3]

    def shifted(self, offset_ned_m) -> Mission:
        """The same mission translated by ``offset_ned_m`` (3,) (re-anchoring after an
        estimator reset). Timing, laps and velocities are unchanged."""
        off = np.asarray(Checker(type(self).__name__).vec3("offset_ned_m", offset_ned_m))
        changes = {
            name: tuple(float(x) for x in np.asarray(getattr(self, name)) + off)
            for name in self._POSITION_FIELDS
        }
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    # -- helpers ------------------------------------------------------------------------------
    @staticmethod
    def _require_finite(t: np.ndarray) -> None:
        if not np.all(np.isfinite(t)):
            raise ValueError(f"t_s: must be finite, got {t!r}")

    def _states(self, t: np.ndarray) -> np.ndarray:
        self._require_finite(t)
        return self._clamped_states(t)

    def _clamped_states(self, t: np.ndarray) -> np.ndarray:
        """States at finite times ``t`` (K,), rest outside [0, duration_s]: (K, 6)."""
        dur = self.duration_s
        states = self._sample(clip(t, 0.0, dur))
        states[(t < 0.0) | (t > dur), 3:] = 0.0
        return states


def line_states(
    origin_ned_m: np.ndarray, unit_ned: np.ndarray, s_m: np.ndarray, sdot_m_s: np.ndarray
) -> np.ndarray:
    """States along straight lines: p = origin + unit s, v = unit sdot.

    Parameters
    ----------
    origin_ned_m : ndarray (3,) or (K, 3)
    unit_ned : ndarray (3,) or (K, 3), unit direction(s)
    s_m, sdot_m_s : ndarray (K,), arc length (m) and speed (m/s)

    Returns
    -------
    ndarray (K, 6)
    """
    out = np.empty((s_m.shape[0], STATE_DIM))
    out[:, :3] = origin_ned_m + unit_ned * s_m[:, None]
    out[:, 3:] = unit_ned * sdot_m_s[:, None]
    return out
