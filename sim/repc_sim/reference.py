"""Reference trajectories of a scenario's mission, sampled in time (NED, m, m/s, m/s^2).

waypoint_laps: one lap = start -> end -> start. Each leg follows a cosine (smooth) profile
    s(t) = (1 - cos(pi t / T)) / 2, peak speed pi D / (2 T) = peak_speed_m_s, so T = pi D / (2 v).
circle: constant speed around center in the given plane, starting at center + radius * e1.
hold: a fixed point.
Time t_s = 0 is the start of the reference (the caller decides when that is).
"""

from __future__ import annotations

import math

import numpy as np

from repc_sim.scenario import Circle, HoldPoint, WaypointLaps

_PLANE_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def duration_s(ref: WaypointLaps | Circle | HoldPoint) -> float:
    """Total duration of the reference."""
    if isinstance(ref, WaypointLaps):
        dist = float(np.linalg.norm(np.subtract(ref.end_ned_m, ref.start_ned_m)))
        leg = math.pi * dist / (2.0 * ref.peak_speed_m_s)
        return 2 * ref.laps * (leg + ref.dwell_s)
    if isinstance(ref, Circle):
        return ref.laps * 2.0 * math.pi * ref.radius_m / ref.speed_m_s
    return ref.duration_s


def sample(
    ref: WaypointLaps | Circle | HoldPoint, t_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos (3,), vel (3,), acc (3,)) of the reference at time t_s (clamped to its span)."""
    t = min(max(t_s, 0.0), duration_s(ref))
    if isinstance(ref, WaypointLaps):
        a, b = np.asarray(ref.start_ned_m, float), np.asarray(ref.end_ned_m, float)
        dist = float(np.linalg.norm(b - a))
        leg = math.pi * dist / (2.0 * ref.peak_speed_m_s)
        period = leg + ref.dwell_s
        k = min(int(t // period), 2 * ref.laps - 1)
        tau = min(t - k * period, leg)
        src, dst = (a, b) if k % 2 == 0 else (b, a)
        w = math.pi / leg
        s = 0.5 * (1.0 - math.cos(w * tau))
        sd = 0.5 * w * math.sin(w * tau)
        sdd = 0.5 * w * w * math.cos(w * tau)
        if tau >= leg:
            sd = sdd = 0.0
        d = dst - src
        return src + s * d, sd * d, sdd * d
    if isinstance(ref, Circle):
        i, j = _PLANE_AXES[ref.plane]
        om = ref.speed_m_s / ref.radius_m
        th = om * t
        pos = np.asarray(ref.center_ned_m, float).copy()
        vel = np.zeros(3)
        acc = np.zeros(3)
        pos[i] += ref.radius_m * math.cos(th)
        pos[j] += ref.radius_m * math.sin(th)
        vel[i], vel[j] = -ref.speed_m_s * math.sin(th), ref.speed_m_s * math.cos(th)
        acc[i], acc[j] = -ref.speed_m_s * om * math.cos(th), -ref.speed_m_s * om * math.sin(th)
        return pos, vel, acc
    return np.asarray(ref.pos_ned_m, float), np.zeros(3), np.zeros(3)
