"""Measurement noise V of the position/velocity source (DESIGN.md section 2.3), pure.

The controller's belief propagation needs ``V``, the covariance of what the state source
measures now (``C`` selects position and velocity, so V is (6, 6) over
(x, y, z, vx, vy, vz) in NED). It is built per block (position, velocity):

1. Reported covariance first. When ODOMETRY carries a usable covariance (known, PSD, see
   :mod:`repc_companion.link.covariance`) the block uses its diagonal (pose_cov[:3, :3],
   vel_cov[:3, :3] in NED). Off-diagonals are not used (PX4 never sends them). Each variance
   is floored at ``sigma_best**2`` so a zero/optimistic report cannot make the belief
   overconfident.
2. Otherwise map the VO quality q in 0..100 to a standard deviation::

       sigma(q) = sigma_best + (sigma_worst - sigma_best) * (1 - q / 100) ** exponent

   (exponent 2 by default: quality falls off slowly near 100, steeply near 0), variance
   ``sigma(q)**2`` on the three axes of the block.
3. Quality -1 (unknown/failed), or anything outside 0..100, gives the conservative
   ``sigma_worst``.

The result says which rule produced each block (``pos_source``, ``vel_source``:
"covariance", "quality" or "worst").

The position source's own report (:func:`measurement_noise_from_source`) comes first when the
daemon has a fresh one: the ODOMETRY, or the VISION_POSITION_ESTIMATE (+ VISION_SPEED_ESTIMATE),
that a VIO or motion-capture bridge sends (component 197 by default, ``link.vo_component_id``;
:mod:`repc_companion.link.position_source`). Its covariance is the noise of the measurement itself,
which is what V means (DESIGN.md 2.3; the paper broadcasts the sensor's changing variance to
Robust EPC, sect. 3.2), whereas the autopilot's covariance is the estimator's posterior after
fusing that measurement with the IMU. Per block (MAVLink's quality: -1 failed, 0 unknown,
1 worst .. 100 best):

1. the block is not measured (its values NaN: a motion-capture system sends no velocity) ->
   ``sigma_worst`` ("unmeasured"): a measurement that carries no information;
2. quality -1 (the source says it failed) -> ``sigma_worst`` ("vo-failed");
3. usable covariance whose three variances are not all exactly 0 (zeros: a sender that does
   not fill it) -> its diagonal floored at ``sigma_best**2`` ("vo-covariance");
4. quality 1..100 -> the quality map ("vo-quality");
5. otherwise the source says nothing usable about the block: ``None`` for the whole V (the
   daemon then uses the autopilot's rules above).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class NoiseMapping:
    """Sigma ranges of the quality map (from config). Units in the names."""

    sigma_pos_best_m: float = 0.02
    sigma_pos_worst_m: float = 0.5
    sigma_vel_best_m_s: float = 0.05
    sigma_vel_worst_m_s: float = 1.0
    exponent: float = 2.0

    def __post_init__(self):
        for kind, best, worst in (
                ("pos", self.sigma_pos_best_m, self.sigma_pos_worst_m),
                ("vel", self.sigma_vel_best_m_s, self.sigma_vel_worst_m_s)):
            if not (0.0 < best <= worst and np.isfinite(worst)):
                unit = "m" if kind == "pos" else "m_s"
                raise ValueError(f"sigma_{kind}_best_{unit}: need 0 < sigma_{kind}_best_{unit} "
                                 f"<= sigma_{kind}_worst_{unit}, got {best} and {worst}")
        if not self.exponent > 0.0:
            raise ValueError(f"exponent must be > 0, got {self.exponent}")


@dataclass(slots=True)
class MeasurementNoise:
    """``V`` (6, 6) diagonal over (pos_ned_m, vel_ned_m_s) and where each block came from (a
    value; not frozen: built every cycle on the latency path, a frozen ``__init__`` costs
    2.5x)."""

    V: np.ndarray
    pos_source: str
    vel_source: str


def sigma_from_quality(quality_pct: int, best: float, worst: float, exponent: float = 2.0):
    """Standard deviation for a quality 0..100; -1 / out of range -> ``worst``."""
    if not 0 <= quality_pct <= 100:
        return worst
    return best + (worst - best) * (1.0 - quality_pct / 100.0) ** exponent


def _floored_diagonal(cov: np.ndarray | None, usable: bool, best: float,
                      zeros_unknown: bool = False) -> list[float] | None:
    """The first three diagonal entries of a usable covariance, each at least best^2; None
    when there is none or one is not finite, or (``zeros_unknown``) when all three are
    exactly 0: a sender that does not fill the covariance (the MAVLink 2 extension of the
    VISION_* messages reads as zeros without it), not a perfect sensor (plain floats: every
    cycle)."""
    if cov is None or not usable:
        return None
    d0, d1, d2 = cov.diagonal()[:3].tolist()
    if not (d0 - d0 == 0.0 and d1 - d1 == 0.0 and d2 - d2 == 0.0):   # not all finite
        return None
    if zeros_unknown and not (d0 or d1 or d2):
        return None
    f = best * best
    return [d0 if d0 > f else f, d1 if d1 > f else f, d2 if d2 > f else f]


def _block(cov: np.ndarray | None, usable: bool, quality_pct: int, best: float, worst: float,
           exponent: float) -> tuple[list[float], str]:
    """Three variances of one block and their source (plain floats: every cycle)."""
    d = _floored_diagonal(cov, usable, best)
    if d is not None:
        return d, "covariance"
    if 0 <= quality_pct <= 100:
        s = sigma_from_quality(quality_pct, best, worst, exponent)
        return [s * s] * 3, "quality"
    return [worst * worst] * 3, "worst"


def measurement_noise(
    quality_pct: int,
    mapping: NoiseMapping,
    pose_cov: np.ndarray | None = None,
    pose_cov_usable: bool = False,
    vel_cov: np.ndarray | None = None,
    vel_cov_usable: bool = False,
) -> MeasurementNoise:
    """Build V from the reported covariances (each (6, 6) or None) and the quality.

    ``*_usable`` is the covariance's ``CovarianceInfo.usable``.
    """
    m = mapping
    pos, pos_src = _block(pose_cov, pose_cov_usable, quality_pct, m.sigma_pos_best_m,
                          m.sigma_pos_worst_m, m.exponent)
    vel, vel_src = _block(vel_cov, vel_cov_usable, quality_pct, m.sigma_vel_best_m_s,
                          m.sigma_vel_worst_m_s, m.exponent)
    return MeasurementNoise(_shared_v(pos + vel, _LAST_V), pos_src, vel_src)


def _shared_v(variances: list[float], cache: list) -> np.ndarray:
    """The read-only diagonal V (6, 6) of six variances: the last one built (``cache[0]``)
    when they repeat (consecutive samples mostly do: floored variances, a constant source
    noise), which also lets the controller skip re-keying its cache."""
    key = tuple(variances)
    last = cache[0]
    if last is not None and last[0] == key:
        return last[1]
    V = np.zeros((6, 6))
    V.flat[::7] = variances
    V.setflags(write=False)
    cache[0] = (key, V)
    return V


# The last V built and its six variances: from the autopilot's report (shared with
# service/_estimate.c) and from the position source's (apart, so that the two do not evict
# each other every cycle).
_LAST_V: list = [None]
_LAST_SOURCE_V: list = [None]


def _source_block(values: np.ndarray, cov: np.ndarray | None, usable: bool, quality_pct: int,
                  best: float, worst: float, exponent: float):
    """Three variances of one block of the source's report and their rule, or None (plain
    floats: on the latency path when the source reports)."""
    a, b, c = values.tolist()
    if not (a - a == 0.0 and b - b == 0.0 and c - c == 0.0):      # a value NaN or inf
        return [worst * worst] * 3, "unmeasured"
    if quality_pct == -1:
        return [worst * worst] * 3, "vo-failed"
    d = _floored_diagonal(cov, usable, best, zeros_unknown=True)
    if d is not None:
        return d, "vo-covariance"
    if 1 <= quality_pct <= 100:
        s = sigma_from_quality(quality_pct, best, worst, exponent)
        return [s * s] * 3, "vo-quality"
    return None


def measurement_noise_from_source(odom, mapping: NoiseMapping) -> MeasurementNoise | None:
    """V from the position source's own report (a decoded
    :class:`~repc_companion.link.codec.Odometry` from the VIO / mocap component, or a
    :class:`~repc_companion.link.position_source.VisionReport`), or None when it says nothing
    usable about the position (see the module docstring)."""
    m = mapping
    pos = _source_block(odom.pos_ned_m, odom.pose_cov, odom.pose_cov_info.usable,
                        odom.quality_pct, m.sigma_pos_best_m, m.sigma_pos_worst_m, m.exponent)
    vel = _source_block(odom.vel_ned_m_s, odom.vel_cov, odom.vel_cov_info.usable,
                        odom.quality_pct, m.sigma_vel_best_m_s, m.sigma_vel_worst_m_s,
                        m.exponent)
    if pos is None or pos[1] == "unmeasured" or vel is None:
        return None
    return MeasurementNoise(_shared_v(pos[0] + vel[0], _LAST_SOURCE_V), pos[1], vel[1])


def measurement_noise_from_odometry(odom, mapping: NoiseMapping) -> MeasurementNoise:
    """:func:`measurement_noise` for a decoded :class:`~repc_companion.link.codec.Odometry`."""
    return measurement_noise(
        odom.quality_pct, mapping,
        odom.pose_cov, odom.pose_cov_info.usable,
        odom.vel_cov, odom.vel_cov_info.usable,
    )
