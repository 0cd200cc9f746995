"""The compiled database-hit cycle of ``RobustEPC.step`` (``_tube_kernel.hit_path``).

When a stored controller is optimal, one cycle is: covariance check, stage-0 tightening and
eq. 19's projection, the tube's box bounds (eqs. 3, 7, 8) and its rule, the tightened limits
(eq. 9), the emptiness test, the QP vectors (eqs. 11-12), the unconstrained optimum, the KKT
test of the stored active set (eqs. 14, 16) and the saturated command (DESIGN.md 2.10). In
numpy that is some sixty calls, each of which costs 5-10x its tight-loop time right after the
loop's sleep; compiled it is one. ``HitPath`` holds the arrays the kernel needs for one model
version and runs it for the candidate controllers the database would try first, in the
database's own order (the last hit, then its time-shifted sets while they are stored). Any
other outcome (a candidate that is not stored, no candidate optimal, an invalid covariance,
x0 outside the nominal set, an empty tightened set, ...) returns None and the caller runs the
numpy step, which stays the reference: the tests compare both paths.

It covers the daemon's configuration: database controller, belief propagation with box
tightening, box state and input sets, an affine (linear) model whose discretization does not
depend on the linearization point. ``HitPath.why_not(ctrl)`` says why it does not apply.
"""

from __future__ import annotations

import numpy as np

from repc_companion.control import kernels

_TUBES = {"paper": 0, "monotone": 1, "anchored": 2}
# The factors of "no candidate" (the kernel then only forms the QP).
_NO_CANDIDATE = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), np.zeros(0))


def _box_rows(poly):
    """(col int64 (r,), coef (r,)) of a box polytope's rows: row j is coef_j z[col_j] <= g_j."""
    if poly.rows == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    col = np.argmax(poly.G != 0.0, axis=1).astype(np.int64)
    return col, np.ascontiguousarray(poly.G[np.arange(poly.rows), col])


def _pairs(poly):
    """(rows int64 (2p,) = [upper; lower], coefs (2p,)) of the box pairs (emptiness test)."""
    pairs = poly.box_pairs(partial=True)
    if pairs is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    up, cu, lo, cl = pairs
    return (np.ascontiguousarray(np.concatenate([up, lo]), dtype=np.int64),
            np.ascontiguousarray(np.concatenate([cu, cl]), dtype=float))


class HitPath:
    """The compiled hit path for one model version of ``ctrl`` (a ``RobustEPC``)."""

    @staticmethod
    def why_not(ctrl) -> str | None:
        """Why the compiled hit path does not apply to ``ctrl`` now (None: it does)."""
        s = ctrl.s
        if ctrl.kernel_impl != "c" or not hasattr(kernels.compiled, "hit_plan"):
            return f"control kernels: {kernels.describe()}"
        if (s.controller, s.uncertainty, s.tightening) != ("experience", "belief", "box"):
            return (f"configuration {s.controller}/{s.uncertainty}/{s.tightening} (covered: "
                    "experience/belief/box)")
        if s.tube not in _TUBES:
            return f"tube rule {s.tube!r}"
        if not (s.state_constraints.is_box() and s.input_constraints.is_box()):
            return "a state or input set that is not a box"
        if ctrl.disc.affine_zoh is None:
            return "a nonlinear model (relinearized every cycle)"
        belief = getattr(ctrl, "_belief", None)
        if belief is None:
            return "no model version yet (the first cycle builds it)"
        if belief.sel is None:
            return "a measurement matrix C that is not a row selection"
        return None

    def __init__(self, ctrl):
        s, prob, model = ctrl.s, ctrl._prob, ctrl.model
        self.version = ctrl._ver
        self.prob = prob
        n, m, N = model.n, model.m, s.horizon
        self.n, self.m, self.N, self.nu, self.rows = n, m, N, prob.nu, prob.rows
        self.col_x, self.coef_x = _box_rows(s.state_constraints)
        self.col_u, self.coef_u = _box_rows(s.input_constraints)
        self.pairs_x, self.pcoef_x = _pairs(s.state_constraints)
        self.pairs_u, self.pcoef_u = _pairs(s.input_constraints)
        self.gx_lim = np.ascontiguousarray(ctrl._gx_lim, dtype=float)
        self.gu_lim = np.ascontiguousarray(ctrl._gu_lim, dtype=float)
        self.tol_x = np.ascontiguousarray(ctrl._tol_x, dtype=float)
        self.gains = np.ascontiguousarray(ctrl._gains, dtype=float)
        belief = ctrl._belief                 # the belief recursion's A_k, W and C = I[sel]
        self.acl, self.w, self.sel = belief.acl, belief.w, belief.sel
        a, b, e = ctrl.disc.affine_zoh
        self.a, self.b, self.e = (np.ascontiguousarray(v, dtype=float) for v in (a, b, e))
        self.fh = np.ascontiguousarray(prob.Fh)
        self.fgx = np.ascontiguousarray(prob.Fgx)
        self.fgu = np.ascontiguousarray(prob.Fgu)
        self.p_unc = np.ascontiguousarray(prob.P_unc)
        # h and z split by linearity (the kernel's ext cache): the part of the state,
        # [mu0; c~] -> h: [-sum_k Fh_r,k | Fh_c], and its image under P_unc
        fh_r = self.fh[:, n:n + N * n].reshape(self.nu, N, n)
        self.fhx = np.ascontiguousarray(np.hstack([-fh_r.sum(axis=1), self.fh[:, :n]]))
        self.pzx = np.ascontiguousarray(self.p_unc @ self.fhx)
        # [valid, ref (N n), u_ref (N m), h_ext (Nm), z_ext (Nm + rows)]
        self.ext = np.zeros(1 + N * n + N * m + self.nu + self.nu + self.rows)
        sat = ctrl._sat
        self.sat = (np.ascontiguousarray(np.concatenate(sat), dtype=float) if sat is not None
                    else np.zeros(0))
        self._saturate = ctrl._saturate      # the numpy step's rule, for later candidates
        self.consts = np.array([ctrl.level_sq, ctrl.db.eps_primal, ctrl.db.eps_dual])
        self._dims = np.array([N, n, m, self.col_x.shape[0], self.col_u.shape[0],
                               _TUBES[s.tube], self.pairs_x.shape[0] // 2,
                               self.pairs_u.shape[0] // 2, self.sel.shape[0],
                               int(sat is not None)],
                              dtype=np.int64)
        self.zero_rho, self.zero_u = np.zeros(n), np.zeros(m)   # no correction
        self.zero_ff = np.zeros((N, m))                          # no feed-forward
        # Output layout of one call: mu0 | dx | du | h | gamma | z | out (u_seq, u_app, flags)
        # | lam (k)
        sizes = (n, (N + 1) * n, N * m, self.nu, self.rows, self.nu + self.rows,
                 self.nu + m + 2)
        self._offsets = np.concatenate([[0], np.cumsum(sizes)]).tolist()
        # The constant arrays are bound once: the kernel holds their buffers while the plan
        # lives (a buffer costs ~1 us right after the loop's sleep; a cycle used to take 46).
        self._plan = kernels.compiled.hit_plan(
            self._dims, self.consts, self.col_x, self.coef_x, self.col_u, self.coef_u,
            self.gx_lim, self.gu_lim, self.tol_x, self.pairs_x, self.pcoef_x, self.pairs_u,
            self.pcoef_u, self.gains, self.a, self.b, self.e, self.fh, self.fgx, self.fgu,
            self.p_unc, self.sat, self.fhx, self.pzx, self.ext, self.acl, self.w, self.sel)

    def run(self, v, x0, cov, ref, rho, u_ff, shift, u_comp, u_star, candidates, eps):
        """One cycle for the first optimal candidate.

        Parameters
        ----------
        v : (p, p) this cycle's measurement noise V (C-contiguous float64)
        x0 : (n,), cov : (n, n), ref : (N, n), rho : (n,), u_star : (m,)
        u_ff : (N, m), shift : (m,), u_comp : (m,)
            The per-stage input reference in deviations from u* is (u_ff - shift) + u_comp:
            the feed-forward u_ff with shift u*, or zeros (both) for u_c at every stage.
        candidates : [(entry id, (idx, minv, cols, wcols)), ...] in the database's order
            (may be empty: then only the QP is formed)
        eps : (eps_primal, eps_dual)

        Returns (code, entry id, lam (k,), arrays): code 0 a candidate is optimal (its id and
        multipliers), 1 none is (the QP is formed: arrays hold h and gamma), negative a case
        the numpy step treats (arrays None). ``arrays``: mu0 (n,), dx (N + 1, n),
        du (N, m), h (Nm,), gamma (rows,), u_seq (Nm,), u_app (m,), projected, saturated.
        """
        o = self._offsets
        if candidates:
            eid, (idx, minv, cols, wcols) = candidates[0]
            k = idx.shape[0]
        else:
            eid, (idx, minv, cols, wcols) = -1, _NO_CANDIDATE
            k = -1
        buf = np.empty(o[-1] + max(k, 0))
        code = kernels.compiled.hit_run(self._plan, k, v, x0, cov, ref, rho, u_ff, u_star,
                                        shift, u_comp, idx, minv, cols, wcols, buf)
        mu0, dx, du, h, gamma, z, out = [buf[o[i]:o[i + 1]] for i in range(7)]
        lam = buf[o[-1]:]
        nu, m = self.nu, self.m
        if code == 1:
            # The next candidates against the same QP: only their KKT test is left.
            for cand, (idx, minv, cols, wcols) in candidates[1:]:
                lam = np.empty(idx.shape[0])
                if kernels.compiled.kkt(z, idx, minv, cols, wcols, eps[0], eps[1], nu, lam,
                                        out[:nu]):
                    eid, code = cand, self._command(x0, mu0, u_star, out)
                    break
        if code < 0:
            return code, -1, None, None
        return code, eid, lam, {
            "mu0": mu0, "dx": dx.reshape(self.N + 1, self.n), "du": du.reshape(self.N, m),
            "h": h, "gamma": gamma, "u_seq": out[:nu], "u_app": out[nu:nu + m],
            "projected": bool(out[nu + m]), "saturated": bool(out[nu + m + 1])}

    def _command(self, x0, mu0, u_star, out) -> int:
        """The applied, saturated command of a later candidate (the kernel forms the first
        one's): u_0 + u* - K_0 (x0 - mu0), clipped to the input box. 0, or -6 (the kernel's
        code for a non-finite command) if not finite."""
        nu, m = self.nu, self.m
        u = out[:m] + u_star
        if out[nu + m]:
            u = u - self.gains[0] @ (x0 - mu0)
        u, sat = self._saturate(u)
        out[nu:nu + m] = u
        out[nu + m + 1] = float(sat)
        return 0 if np.isfinite(u).all() else -6
