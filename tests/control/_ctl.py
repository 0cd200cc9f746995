"""Shared helpers of the control acceptance tests: independent reference implementations.

Everything here is written from the paper / DESIGN.md section 2, not from the code under test,
so that the tests compare the core against a second derivation:

* ``qp_reference``: quadprog (Goldfarb-Idnani dual active set, high accuracy) on
  min 1/2 u'Hu + h'u s.t. Gamma u <= gamma.
* ``independent_condensed``: H, h, Gamma, gamma of eq. 12 built by simulating the affine model
  (impulse responses), not from the code's prediction matrices.
* ``riccati_gains``: the finite-horizon LQR gains by an explicit dynamic programme.
"""

from __future__ import annotations

import numpy as np
import quadprog

from repc_companion.control.constraints import Polytope
from repc_companion.control.settings import EPCSettings
from repc_companion.vehicle import QUADROTOR_0_79KG, QuadrotorTranslational
from repc_companion.vehicle.base import DynamicsModel

G_M_S2 = QUADROTOR_0_79KG.gravity_m_s2

# Optimality tolerance of a database hit against quadprog (absolute, scaled by max(1, |u|_inf)).
U_TOL = 1e-7


class DoubleIntegrator(DynamicsModel):
    """One axis: x = [p (m), v (m/s)], u = a (m/s^2); p_dot = v, v_dot = u. Linear, u* = 0."""

    n = 2
    m = 1
    state_names = ("pos_m", "vel_m_s")
    input_names = ("acc_m_s2",)
    is_linear = True

    def f(self, x, u):
        return np.array([x[1], u[0]], dtype=float)

    def jacobians(self, x, u):
        return np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])

    def nominal_input(self, x):
        return np.zeros(1)

    def affine_terms(self):
        a, b = self.jacobians(None, None)
        return a, b, np.zeros(2)


def double_integrator_ab(dt: float, axes: int = 1):
    """Analytic ZOH of p_dot = v, v_dot = u per axis, state [p (axes); v (axes)]."""
    eye = np.eye(axes)
    a = np.block([[eye, dt * eye], [np.zeros((axes, axes)), eye]])
    b = np.vstack([0.5 * dt * dt * eye, dt * eye])
    return a, b


def qp_reference(H, h, Gamma, gamma):
    """quadprog solution of min 1/2 u'Hu + h'u s.t. Gamma u <= gamma (raises if infeasible)."""
    H = np.asarray(H, dtype=float)
    Hs = 0.5 * (H + H.T)
    if Gamma.shape[0] == 0:
        return np.linalg.solve(Hs, -h)
    sol = quadprog.solve_qp(Hs, -np.asarray(h, float), -np.asarray(Gamma, float).T,
                            -np.asarray(gamma, float), 0)
    return sol[0]


def assert_u_close(u, u_ref, what=""):
    scale = max(1.0, float(np.max(np.abs(u_ref))))
    err = float(np.max(np.abs(np.asarray(u) - u_ref)))
    assert err <= U_TOL * scale, (
        f"{what}: |u - u_quadprog|_inf = {err:.3e} > {U_TOL:g} * {scale:.3g}")
    return err


def riccati_gains(a, b, q, r, horizon, q_terminal=None):
    """Finite-horizon LQR by dynamic programming on V_k(x) = x'P_k x (independent code).

    Cost sum_{k=0}^{N-1} x_{k+1}'Q_{k+1} x_{k+1} + u_k'R u_k with Q_N = q_terminal.
    Returns K_0..K_{N-1} with u_k = -K_k x_k.
    """
    _n, _m = b.shape
    p_next = np.array(q if q_terminal is None else q_terminal, dtype=float)  # V_N
    gains = [None] * horizon
    for k in reversed(range(horizon)):
        # minimize u'Ru + (Ax + Bu)'P (Ax + Bu) over u: (R + B'PB) u = -B'PA x
        m_uu = r + b.T @ p_next @ b
        m_ux = b.T @ p_next @ a
        kk = np.linalg.solve(m_uu, m_ux)
        gains[k] = kk
        # value at x_k (k >= 1 carries its own stage weight Q)
        acl = a - b @ kk
        p_k = acl.T @ p_next @ acl + kk.T @ r @ kk
        p_next = q + p_k
    return np.array(gains)


def belief_recursion(acl_list, sigma0, w, c, v):
    """Eq. 3 with the ancillary loop, written out step by step (independent of tube.py)."""
    out = [np.array(sigma0, dtype=float)]
    s = out[0]
    for acl in acl_list:
        p = acl @ s @ acl.T + w
        if c.shape[0]:
            ell = c @ p @ c.T + v
            gain = p @ c.T @ np.linalg.inv(ell)
            s = (np.eye(p.shape[0]) - gain @ c) @ p
            s = 0.5 * (s + s.T)
        else:
            s = p
        out.append(s)
    return np.array(out)


def _solve_ld(m, r):
    """m^-1 r in long double (Gaussian elimination, partial pivoting; m small)."""
    m, r = m.copy(), r.copy()
    k = m.shape[0]
    for c in range(k):
        piv = c + int(np.argmax(np.abs(m[c:, c])))
        m[[c, piv]], r[[c, piv]] = m[[piv, c]], r[[piv, c]]
        for i in range(c + 1, k):
            f = m[i, c] / m[c, c]
            m[i, c:] -= f * m[c, c:]
            r[i] -= f * r[c]
    out = np.zeros_like(r)
    for i in reversed(range(k)):
        out[i] = (r[i] - m[i, i + 1:] @ out[i + 1:]) / m[i, i]
    return out


def belief_recursion_ld(a, b, gains, w, c, s0, v):
    """Eq. 3 with the ancillary loop in long double: Sigma_0..Sigma_N (N+1, n, n), a yardstick
    for the float64 implementations (symmetrized each stage)."""
    ld = np.longdouble
    a, b, gains, w, c, v = (np.asarray(x, dtype=ld) for x in (a, b, gains, w, c, v))
    s = np.asarray(s0, dtype=ld)
    s = (s + s.T) / 2
    out = [s]
    for k in range(gains.shape[0]):
        acl = a - b @ gains[k]
        p = acl @ s @ acl.T + w
        s = p
        if c.shape[0]:
            pct = p @ c.T
            s = p - pct @ _solve_ld(c @ pct + v, pct.T)
        s = (s + s.T) / 2
        out.append(s)
    return np.array(out)


def independent_condensed(a, b, c_tilde, q, r, q_terminal, horizon, gx, gx_tight, gu, gu_tight,
                          x_star, u_star, ref_abs, u_c):
    """(H, h, Gamma, gamma) of eq. 12 by simulating x_{k+1} = A x_k + B u_k + c~ in deviations.

    ref_abs : (N, n) absolute reference r_1..r_N; gx_tight (N, rx), gu_tight (N, ru) absolute.
    """
    n, m = b.shape
    N = horizon
    nu = N * m
    # Affine map u -> x_1..x_N (deviations from x*): x = M u + c by simulation.
    def sim(u_flat, with_c):
        x = np.zeros(n)
        xs = []
        for k in range(N):
            x = a @ x + b @ u_flat[k * m:(k + 1) * m] + (c_tilde if with_c else 0.0)
            xs.append(x)
        return np.concatenate(xs)

    c_vec = sim(np.zeros(nu), True)
    M = np.column_stack([sim(e, False) for e in np.eye(nu)])
    qbar = np.zeros((N * n, N * n))
    for k in range(N):
        qbar[k * n:(k + 1) * n, k * n:(k + 1) * n] = q if k < N - 1 else q_terminal
    rbar = np.kron(np.eye(N), r)
    rdev = (np.asarray(ref_abs, float) - x_star).reshape(-1)
    uc = np.tile(u_c, N)
    H = M.T @ qbar @ M + rbar
    h = M.T @ qbar @ (c_vec - rdev) - rbar @ uc
    rows_g, rows_b = [], []
    for k in range(N):
        for j in range(gx.shape[0]):
            row = np.zeros(nu)
            row[:] = gx[j] @ M[k * n:(k + 1) * n]
            rows_g.append(row)
            rows_b.append(gx_tight[k, j] - gx[j] @ (x_star + c_vec[k * n:(k + 1) * n]))
    for k in range(N):
        for j in range(gu.shape[0]):
            row = np.zeros(nu)
            row[k * m:(k + 1) * m] = gu[j]
            rows_g.append(row)
            rows_b.append(gu_tight[k, j] - gu[j] @ u_star)
    Gamma = np.array(rows_g) if rows_g else np.zeros((0, nu))
    return H, h, Gamma, np.array(rows_b)


def quad_model():
    return QuadrotorTranslational(QUADROTOR_0_79KG)


def quad_settings(**kw) -> EPCSettings:
    """The product-like quadrotor settings: velocity box, the vehicle's input box, N = 25."""
    vmax = kw.pop("vmax", 1.0)
    g_in, lim_in = QUADROTOR_0_79KG.input_constraint_rows()
    sc = Polytope.box(6, {3: (-vmax, vmax), 4: (-vmax, vmax), 5: (-vmax, vmax)})
    base = dict(q=[10.0, 10.0, 10.0, 1.0, 1.0, 1.0], r=0.1, horizon=25, dt_s=0.01,
                process_noise=1e-6, alpha=0.05, meas_noise=1e-4)
    base.update(kw)
    return EPCSettings(6, 3, sc, Polytope(g_in, lim_in), **base)


def quad_tighten(settings, delta_x, delta_u):
    """Absolute tightened limits from reported bounds: g - |G| delta (eq. 9 with |G|)."""
    gx, gxl = settings.state_constraints.G, settings.state_constraints.g
    gu, gul = settings.input_constraints.G, settings.input_constraints.g
    return (gxl[None] - delta_x[1:] @ np.abs(gx).T, gul[None] - delta_u @ np.abs(gu).T)
