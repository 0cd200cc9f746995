"""Ancillary feedback gains (DESIGN.md 2.2; the paper's eq. 17 is the same unconstrained gain).

Convention used everywhere in this package: u^S_k = u_k - K_k (x_k - mu_k), so the error
dynamics are A - B K_k.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def finite_horizon_lqr(a, b, q, r, horizon: int, p_terminal=None):
    """Time-varying LQR gains by the backward Riccati recursion.

    Parameters
    ----------
    a : (n, n), b : (n, m), q : (n, n), r : (m, m)
    horizon : N
    p_terminal : (n, n) or None (None: the stage weight Q, as the MPC cost of eq. 11)

    Returns
    -------
    gains : ndarray, shape (N, m, n)
        K_0 .. K_{N-1}, with u_k = -K_k x_k minimizing sum_{k<N} x_{k+1}'Q x_{k+1} + u_k'R u_k.
    """
    p = np.array(q if p_terminal is None else p_terminal, dtype=float)
    n, m = b.shape
    gains = np.empty((horizon, m, n))
    for k in range(horizon - 1, -1, -1):
        btp = b.T @ p
        gains[k] = np.linalg.solve(r + btp @ b, btp @ a)
        p = q + a.T @ p @ (a - b @ gains[k]) if k > 0 else p
    return gains


def dare_gain(a, b, q, r):
    """Infinite-horizon discrete LQR: (K (m,n), P (n,n)) from scipy's DARE solver."""
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    return k, p
