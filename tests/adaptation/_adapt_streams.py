"""Shared streams for the adaptation tests: a known smooth disturbance over a flown path."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT_S = 0.01
G_M_S2 = 9.80665


def wind_acceleration(pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray) -> np.ndarray:
    """A known smooth, spatially varying disturbance acceleration (m/s^2), shape (..., 3).

    Linear drag (0.25 1/s) towards a wind that blows east at 6 m/s modulated along the north
    axis, with a weak vertical component that varies with east and north position.
    """
    pn, pe = pos_ned_m[..., 0], pos_ned_m[..., 1]
    wind = np.stack(
        [
            1.5 * np.sin(0.8 * pe),
            6.0 * (1.0 + 0.4 * np.sin(1.1 * pn)),
            0.8 * np.cos(0.9 * pn + 0.5 * pe),
        ],
        axis=-1,
    )
    return 0.25 * (wind - vel_ned_m_s)


@dataclass(frozen=True)
class Stream:
    """Learner samples: zeta (N, 9) = (p, v, u) and residual rho (N, 3) = dt * acceleration."""

    zeta: np.ndarray
    rho: np.ndarray  # noisy targets
    rho_true: np.ndarray  # noise-free


def flown_path(n_steps: int, rng: np.random.Generator, phase: float = 0.0) -> np.ndarray:
    """zeta along a back-and-forth path (north +-1.8 m, as the paper's Fig. 7) with wander."""
    t = np.arange(n_steps) * DT_S
    w_n, w_e, w_d = 0.6, 0.31, 0.47
    pos = np.stack(
        [
            1.8 * np.sin(w_n * t + phase),
            0.4 * np.sin(w_e * t + 2.0 * phase),
            -1.5 + 0.3 * np.sin(w_d * t + phase),
        ],
        axis=1,
    )
    vel = np.stack(
        [
            1.8 * w_n * np.cos(w_n * t + phase),
            0.4 * w_e * np.cos(w_e * t + 2.0 * phase),
            0.3 * w_d * np.cos(w_d * t + phase),
        ],
        axis=1,
    )
    acc_ref = -np.stack([1.8 * w_n**2, 0.4 * w_e**2, 0.3 * w_d**2]) * (pos - [0.0, 0.0, -1.5])
    u = acc_ref - wind_acceleration(pos, vel) - np.array([0.0, 0.0, G_M_S2])
    u += 0.05 * rng.standard_normal(u.shape)
    return np.hstack([pos, vel, u])


def make_stream(n_steps: int, seed: int, phase: float = 0.0, noise: float = 2e-4) -> Stream:
    rng = np.random.default_rng(seed)
    zeta = flown_path(n_steps, rng, phase)
    rho_true = DT_S * wind_acceleration(zeta[:, 0:3], zeta[:, 3:6])
    return Stream(zeta, rho_true + noise * rng.standard_normal(rho_true.shape), rho_true)


def nmse(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Normalized MSE per output (p,): mean squared error over the variance of the truth."""
    return ((pred - truth) ** 2).mean(axis=0) / truth.var(axis=0)
