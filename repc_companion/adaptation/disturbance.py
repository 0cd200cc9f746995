"""How an input-like disturbance enters the discrete model: the matrix E_d of the mapping.

The learned residual is explained by a disturbance d in input units (for the quadrotor an
acceleration in m/s^2: wind drag, a wrong hover thrust) that acts on the learned rows directly.
When the input reaches those rows through actuator dynamics (the thrust lag of
``QuadrotorTranslationalLag``), d does not: B_d is then the wrong map (its velocity rows are
~dt^2 / (2 lag) instead of dt, so d would come out 2 lag / dt times too large).

For linear models the actuator states are the input-driven rows outside the learned rows. With
them quasi-static (a = -A_aa^-1 (A_ap x_p + B_a u)), the input acts on the other rows through

    E_c[p] = B_p - A_pa A_aa^-1 B_a,   E_c[a] = 0

and E_d is its zero-order hold with A_c. Without actuator states E_c = B_c, so E_d = B_d.
At steady state the actuator states follow the input, so u_c = -d still cancels d.
"""

from __future__ import annotations

import numpy as np

from repc_companion.control.discretize import zoh


def continuous_disturbance_matrix(a_c: np.ndarray, b_c: np.ndarray,
                                  learned_rows: tuple[int, ...]) -> np.ndarray | None:
    """E_c (n, m) from A_c (n, n), B_c (n, m); None if the actuator block is singular."""
    n = a_c.shape[0]
    driven = np.flatnonzero(np.any(b_c != 0.0, axis=1))
    act = np.array([i for i in driven if i not in set(learned_rows)], dtype=int)
    if act.size == 0:
        return b_c.copy()
    plant = np.setdiff1d(np.arange(n), act)
    a_aa = a_c[np.ix_(act, act)]
    if np.linalg.cond(a_aa) > 1e12:
        return None
    e_c = np.zeros_like(b_c)
    e_c[plant] = b_c[plant] - a_c[np.ix_(plant, act)] @ np.linalg.solve(a_aa, b_c[act])
    return e_c


def disturbance_matrix(model, learned_rows: tuple[int, ...], dt_s: float) -> np.ndarray | None:
    """E_d (n, m) for a linear ``DynamicsModel``; None for nonlinear models (use B_d)."""
    if not getattr(model, "is_linear", False):
        return None
    a_c, b_c, _ = (np.asarray(t, dtype=float) for t in model.affine_terms())
    e_c = continuous_disturbance_matrix(a_c, b_c, learned_rows)
    if e_c is None:
        return None
    return zoh(a_c, e_c, np.zeros(a_c.shape[0]), dt_s)[1]
