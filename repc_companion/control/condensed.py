"""The condensed QP of eqs. 11-12 in deviations from (x* = mu_0, u*).

``CondensedProblem`` holds everything that depends only on (A, B, Q, R, G): it is built once
per model version and reused; per cycle only the vectors h and gamma are formed (``vectors``).

    x = Bc u + c,  c_k = sum_{i<k} A^i c~                                   (eq. 11-12)
    H = Bc^T Q Bc + R,  h = Bc^T Q (c - r) - R u_ref
    Gamma = [Gx Bc; Gu],  gamma = [g~x - Gx c; g~u]

Row layout of Gamma: state rows stage-major (row k*rx + j constrains x_{k+1}), then input rows
(N*rx + k*ru + j constrains u_k). ``row_stage`` and ``row_kind`` record it.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def _block_diag_repeat(block: np.ndarray, times: int) -> np.ndarray:
    """blkdiag(block, ..., block) (``times`` copies) for a (p, q) block -> (times p, times q)."""
    p, q = block.shape
    out = np.zeros((times, p, times, q))
    i = np.arange(times)
    out[i, :, i, :] = block
    return out.reshape(times * p, times * q)


class CondensedProblem:
    """Model-dependent matrices of the condensed QP.

    Parameters
    ----------
    a : (n, n), b : (n, m)
    q : (n, n) stage weight, r : (m, m), q_terminal : (n, n)
    horizon : N
    gx : (rx, n) state-constraint rows, gu : (ru, m) input-constraint rows
    """

    def __init__(self, a, b, q, r, q_terminal, horizon: int, gx, gu):
        n, m = b.shape
        N = horizon
        self.n, self.m, self.N = n, m, N
        self.rx, self.ru = gx.shape[0], gu.shape[0]
        # Powers of A and the prediction matrices, built blockwise without Python loops
        # over blocks (this runs every cycle for a relinearized model).
        powers = np.empty((N + 1, n, n))
        powers[0] = np.eye(n)
        for k in range(N):
            powers[k + 1] = a @ powers[k]
        akb = powers[:N] @ b                                        # (N, n, m): A^k B
        kk, jj = np.tril_indices(N)
        bc4 = np.zeros((N, n, N, m))
        bc4[kk, :, jj, :] = akb[kk - jj]
        bc = bc4.reshape(N * n, N * m)
        phi3 = np.cumsum(powers[:N], axis=0)                        # (N, n, n)
        phi = phi3.reshape(N * n, n)
        qs = np.empty((N, n, n))
        qs[:] = q
        qs[-1] = q_terminal
        rbar = _block_diag_repeat(r, N)
        self.Bc, self.Phi, self.Rbar = bc, phi, rbar
        # Bc^T Qbar without forming Qbar: block (j, k) = (A^{k-j} B)^T Q_k.
        bq = np.einsum("knjm,kno->jmko", bc4, qs).reshape(N * m, N * n)
        self.H = bq @ bc + rbar
        self.H = 0.5 * (self.H + self.H.T)
        # h = Fc c~ - Fr r - Rbar u_ref as one product with [c~; r; u_ref]: u_ref (N m) is
        # the input the cost is centred on per stage, in deviations from u* (the paper's u_c
        # repeated, or u_c plus a feed-forward of the reference; DESIGN.md 2.7).
        self.Fh = np.hstack([bq @ phi, -bq, -rbar])                 # (Nm, n + Nn + Nm)
        # gamma_x = g~x - (1_N kron Gx) x* - Gx Phi c~ as one product with [x*; c~].
        gx_phi = np.einsum("rn,knl->krl", gx, phi3).reshape(N * self.rx, n)
        self.Fgx = np.hstack([np.tile(gx, (N, 1)), gx_phi])         # (N rx, 2n)
        self.Fgu = np.tile(gu, (N, 1))                              # (N ru, m)
        gx_bc = np.einsum("rn,knjm->krjm", gx, bc4).reshape(N * self.rx, N * m)
        self.Gamma = np.vstack([gx_bc, _block_diag_repeat(gu, N)])
        self.gx, self.gu = gx, gu
        self.rows = self.Gamma.shape[0]
        self._v_h = np.empty(self.Fh.shape[1])   # scratch of vectors()
        self._v_g = np.empty(2 * n)
        self.row_stage = np.concatenate(
            [np.repeat(np.arange(N), self.rx), np.repeat(np.arange(N), self.ru)]
        ).astype(np.int64)
        self.row_kind = np.concatenate(
            [np.zeros(N * self.rx, np.int8), np.ones(N * self.ru, np.int8)]
        )
        self.row_local = np.concatenate(
            [np.tile(np.arange(self.rx), N), np.tile(np.arange(self.ru), N)]
        ).astype(np.int64)
        # Factorization and the dual-space Gram matrix used by every database entry.
        self.chol = scipy.linalg.cho_factor(self.H, lower=True)
        self.Hinv = scipy.linalg.cho_solve(self.chol, np.eye(N * m))
        self.Hinv = 0.5 * (self.Hinv + self.Hinv.T)
        self.W = self.Hinv @ self.Gamma.T          # (Nm, rows) = H^-1 Gamma^T
        self.Gram = self.Gamma @ self.W            # (rows, rows) = Gamma H^-1 Gamma^T
        self.Gram = 0.5 * (self.Gram + self.Gram.T)
        # u_unc = -H^-1 h and Gamma u_unc from one product.
        self.P_unc = np.vstack([-self.Hinv, -(self.Gamma @ self.Hinv)])
        # L^-1 Gamma^T (H = L L^T): its columns span the dual space; rank tests use it.
        self.LinvGT = scipy.linalg.solve_triangular(self.chol[0], self.Gamma.T, lower=True)

    @property
    def nu(self) -> int:
        return self.N * self.m

    def vectors(self, c_tilde, r_dev, u_c, gx_tight, gu_tight, x_star, u_star):
        """Per-cycle (h (Nm,), gamma (rows,)).

        Parameters
        ----------
        c_tilde : (n,) model constant term incl. rho^
        r_dev : (N, n) reference minus x*
        u_c : (m,) input reference (deviation from u*: the compensation input), repeated over
            the horizon, or (N, m) one per stage (u_0 .. u_{N-1})
        gx_tight : (N, rx) tightened state limits per stage (absolute, for x_1..x_N)
        gu_tight : (N, ru) tightened input limits per stage (absolute, for u_0..u_{N-1})
        x_star : (n,), u_star : (m,)
        """
        # The stacked right-hand sides go into scratch vectors (not returned); h and gamma
        # are new arrays every call (the caller keeps them: last_qp, solve requests).
        n, nr = self.n, self.N * self.n
        v = self._v_h                                # [c~; r (N n); u_c]
        v[:n] = c_tilde
        v[n:n + nr] = r_dev.reshape(-1)
        v[n + nr:].reshape(self.N, self.m)[:] = u_c
        h = self.Fh @ v
        w = self._v_g                                # [x*; c~]
        w[:n] = x_star
        w[n:] = c_tilde
        gamma = np.empty(self.rows)
        nx = self.N * self.rx
        np.subtract(gx_tight.reshape(-1), self.Fgx @ w, out=gamma[:nx])
        np.subtract(gu_tight.reshape(-1), self.Fgu @ u_star, out=gamma[nx:])
        return h, gamma

    def shift_rows(self, rows: np.ndarray, keep_tail: bool) -> np.ndarray:
        """The time-shifted active set: stage k -> k-1, stage-0 rows dropped.

        With ``keep_tail`` the rows active at the last stage stay active there too.
        """
        rows = np.asarray(rows, dtype=np.int64)
        stage = self.row_stage[rows]
        kind = self.row_kind[rows]
        local = self.row_local[rows]
        keep = stage > 0
        ns = stage[keep] - 1
        out = [self._row_index(kind[keep], ns, local[keep])]
        if keep_tail:
            tail = stage == self.N - 1
            out.append(self._row_index(kind[tail], stage[tail], local[tail]))
        return np.unique(np.concatenate(out))

    def _row_index(self, kind, stage, local):
        state_idx = stage * self.rx + local
        input_idx = self.N * self.rx + stage * self.ru + local
        return np.where(kind == 0, state_idx, input_idx).astype(np.int64)


def soft_qp(prob: CondensedProblem, rho_linear: float, rho_quadratic: float):
    """Matrices of the slack-softened QP over z = [u (Nm); s (N rx)] (state rows only soft).

    Returns (H_s, Gamma_s, h_extra (N rx,)); the per-cycle vectors are
    h_s = [h; rho_linear * 1] and gamma_s = [gamma_x; gamma_u; 0].
    """
    nx_rows = prob.N * prob.rx
    nu = prob.nu
    hs = scipy.linalg.block_diag(prob.H, rho_quadratic * np.eye(nx_rows))
    top = np.hstack([prob.Gamma[:nx_rows], -np.eye(nx_rows)])
    mid = np.hstack([prob.Gamma[nx_rows:], np.zeros((prob.N * prob.ru, nx_rows))])
    bot = np.hstack([np.zeros((nx_rows, nu)), -np.eye(nx_rows)])
    gs = np.vstack([top, mid, bot])
    return hs, gs, np.full(nx_rows, rho_linear)
