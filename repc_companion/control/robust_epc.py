"""The Robust EPC facade: one ``step()`` per control cycle (paper Alg. 1, DESIGN.md section 2).

    ctrl = RobustEPC(model, settings)
    result = ctrl.step(Estimate(x, cov), reference, correction)

``step`` never raises on bad numbers: it returns a ``ControlResult`` whose ``status`` says what
happened and whose ``u_applied`` is always finite. New controllers are solved off the control
path (``take_requests`` / ``merge``) or, for offline simulation, inline or after a delay.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from repc_companion.control import kernels
from repc_companion.control.condensed import CondensedProblem, soft_qp
from repc_companion.control.correction import ModelCorrection
from repc_companion.control.database import ExperienceDatabase
from repc_companion.control.discretize import Discretizer
from repc_companion.control.hit_path import HitPath
from repc_companion.control.lqr import dare_gain, finite_horizon_lqr
from repc_companion.control.qp import make_backend
from repc_companion.control.settings import EPCSettings
from repc_companion.control.solver_jobs import Solver, SolveRequest, SolveResult
from repc_companion.control.tube import (
    BeliefPropagator,
    box_bounds,
    chi2_quantile,
    covariance_problem,
    diag_bounds,
    input_covariances,
    input_variances,
    normal_quantile,
    tighten_box,
    tighten_marginal,
)
from repc_companion.vehicle.base import DynamicsModel


def _plain(a, shape) -> bool:
    """``a`` is a C-contiguous float64 ndarray of ``shape`` (what the compiled path takes)."""
    return (type(a) is np.ndarray and a.shape == shape and a.dtype == np.float64
            and a.flags.c_contiguous)


class Status(StrEnum):
    OK = "ok"                          # database hit
    INTERMEDIATE = "intermediate"      # miss: the short-horizon soft QP was applied
    ONLINE_QP = "online_qp"            # R-MPC baseline solved its QP
    REACTIVE = "reactive"              # reactive baseline
    RECOVERY = "recovery"              # x0 outside the nominal set: intermediate with slack
    BAD_ESTIMATE = "bad_estimate"      # NaN/Inf state: hover/neutral output
    BAD_COVARIANCE = "bad_covariance"  # invalid covariance: fallback bound used
    BAD_REFERENCE = "bad_reference"    # NaN/Inf or mis-shaped reference: hold position
    BAD_CORRECTION = "bad_correction"  # non-finite learned correction: ignored
    TIGHTENED_EMPTY = "tightened_empty"  # bounds leave no feasible set: soft QP
    SOLVER_FAILED = "solver_failed"    # the online QP failed: neutral output


GOOD = frozenset({Status.OK, Status.INTERMEDIATE, Status.ONLINE_QP, Status.REACTIVE})


@dataclass(slots=True)
class Estimate:
    """The estimator output for one cycle (a value; not frozen: built every cycle on the
    latency path, where a frozen dataclass's ``__init__`` costs 2.5x).

    x : (n,) mean; cov : (n, n) covariance of the controlled states;
    meas_cov : (p, p) measurement noise of the position/velocity source now, or None.
    """

    x: np.ndarray
    cov: np.ndarray
    meas_cov: np.ndarray | None = None


@dataclass
class ControlResult:
    """What one cycle decided. Arrays: u_applied (m,), mu0 (n,), delta_x (N+1, n),
    delta_u (N, m), u_sequence (N m,) in deviations (None for reactive)."""

    status: Status
    reason: str
    u_applied: np.ndarray
    mu0: np.ndarray
    delta_x: np.ndarray
    delta_u: np.ndarray
    controller_index: int = -1
    hit: bool = False
    derived: bool = False
    saturated: bool = False
    u_sequence: np.ndarray | None = None
    timings_us: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status in GOOD


class RobustEPC:
    """Robust EPC and its baselines for one model (see ``EPCSettings.for_mode``)."""

    def __init__(self, model: DynamicsModel, settings: EPCSettings,
                 database: ExperienceDatabase | None = None):
        if (settings.n, settings.m) != (model.n, model.m):
            raise ValueError(f"settings are for n={settings.n}, m={settings.m} but the model has "
                             f"n={model.n}, m={model.m}")
        self.model = model
        self.s = settings
        self.disc = Discretizer(model, settings.dt_s)
        self.db = database or self._new_database()
        self.level = (chi2_quantile(settings.alpha, model.n)
                      if settings.tightening == "box" else normal_quantile(settings.alpha))
        # delta = scale * sigma per axis: sqrt(chi2) for the box (eq. 7), z for marginal rows.
        self.scale = math.sqrt(self.level) if settings.tightening == "box" else self.level
        self.level_sq = self.scale ** 2
        self._gx = settings.state_constraints.G
        self._gx_lim = settings.state_constraints.g
        self._gu = settings.input_constraints.G
        self._gu_lim = settings.input_constraints.g
        self._box_x = settings.state_constraints.box_bounds()
        self._box_u = settings.input_constraints.box_bounds()
        self._width_x = self._width_matrix(settings.state_constraints)
        self._width_u = self._width_matrix(settings.input_constraints)
        self._sat = self._box_u if settings.input_constraints.rows else None
        # |G|^T of eq. 9 and eq. 19's rounding tolerance, once (per-cycle temporaries).
        self._agx_t = np.abs(self._gx).T
        self._agu_t = np.abs(self._gu).T
        self._tol_x = settings.eps_primal * (1.0 + np.abs(self._gx_lim))
        # "c": the compiled covariance check and box bounds (control/kernels.py), else numpy;
        # REPC_CONTROL_KERNELS=numpy forces numpy (read here and per model version).
        self.kernel_impl = kernels.resolve()
        self._ver = None
        self._online = make_backend(settings.online_backend)
        self._hard_i = make_backend("daqp")
        self._solver = Solver(settings.solver_backend, settings.active_tol)
        self._pending: deque = deque()
        self._ready: deque = deque()
        self.step_count = 0
        self.last_qp: tuple[np.ndarray, np.ndarray] | None = None  # (h, gamma) of the last cycle
        self._u_star_safe = model.nominal_input(np.zeros(model.n))
        # The compiled hit path (control/hit_path.py); False: always the numpy step (its
        # reference in the tests).
        self.use_hit_path = True
        self._hit_path = None          # the compiled hit path of the current model version
        self._cand_key = None          # (last hit, db.changes) of the cached candidate ids
        self._cand_ids: list[int] = []
        self._pred_id = -1             # looked-ahead entry for the next cycle (prepare_next)
        self.stats = {"hits": 0, "misses": 0, "derived": 0, "added": 0, "rejected": 0,
                      "solve_failed": 0, "dropped_requests": 0, "compiled_hits": 0,
                      "looked_ahead": 0}

    # ------------------------------------------------------------ model caches
    def _model_caches(self, x_lin, u_lin):
        dm = self.disc.linearize(x_lin, u_lin)
        ver = self.disc.version
        if ver != self._ver:
            s = self.s
            q_term = s.q
            if s.terminal == "dare":
                q_term = dare_gain(dm.A, dm.B, s.q, s.r)[1]
            self._gains = finite_horizon_lqr(dm.A, dm.B, s.q, s.r, s.horizon, q_term)
            self._k_inf = dare_gain(dm.A, dm.B, s.q, s.r)[0] if s.controller == "reactive" \
                else self._gains[0]
            self._prob = CondensedProblem(dm.A, dm.B, s.q, s.r, q_term, s.horizon,
                                          self._gx, self._gu)
            ni = min(s.intermediate_horizon, s.horizon)
            self._prob_i = CondensedProblem(dm.A, dm.B, s.q, s.r, q_term, ni, self._gx, self._gu)
            hs, gs, self._slack_h = soft_qp(
                self._prob if s.controller == "online-qp" else self._prob_i,
                s.slack_linear, s.slack_quadratic)
            self._soft_H, self._soft_G = hs, gs
            self._online.setup(hs, gs, key=("soft", ver))
            self.db.set_problem(self._prob)
            self._belief = BeliefPropagator(dm.A, dm.B, self._gains, s.process_noise,
                                            s.meas_matrix, impl=self.kernel_impl)
            self._ver = ver
        return dm

    # ------------------------------------------------------------ bounds
    def _fallback_sigma(self):
        """(n, n) the covariance assumed when the estimate's cannot be used:
        ``settings.fallback_cov``, else the one whose bound is ``fixed_delta_x`` (0.1)."""
        s = self.s
        if s.fallback_cov is not None:
            return s.fallback_cov
        n = self.model.n
        delta = s.fixed_delta_x if s.fixed_delta_x is not None else np.full(n, 0.1)
        return np.diag(delta ** 2 / self.level_sq)

    def _fallback_bounds(self, offset0=None):
        """:meth:`_bounds` for the fallback covariance held at every stage (no propagation):
        the conservative tube when the belief recursion has no finite answer."""
        s = self.s
        N, n = s.horizon, self.model.n
        sigma = np.broadcast_to(self._fallback_sigma(), (N + 1, n, n))
        dx = box_bounds(sigma, self.level_sq)
        du = diag_bounds(input_variances(self._gains, sigma), self.level_sq)
        if s.tightening == "box":
            return (tighten_box(self._gx, self._gx_lim, dx[1:]),
                    tighten_box(self._gu, self._gu_lim, du), dx, du)
        gx_t = tighten_marginal(self._gx, self._gx_lim, sigma[1:], self.level)
        gu_t = tighten_marginal(self._gu, self._gu_lim, input_covariances(self._gains, sigma),
                                self.level)
        if offset0 is not None:
            gx_t = gx_t - self._offset_margin(offset0)
        return gx_t, gu_t, dx, du

    def _bounds(self, sigma0, meas_cov, offset0=None):
        """Tightened limits per stage and the delta bounds (eqs. 3, 7-9). ``offset0`` (n,):
        x0 - mu0 of eq. 19's projection (None: none), used by the marginal tightening."""
        s = self.s
        N, n, m = s.horizon, self.model.n, self.model.m
        if s.uncertainty == "none":
            dx = np.zeros((N + 1, n))
            du = np.zeros((N, m))
            return np.tile(self._gx_lim, (N, 1)), np.tile(self._gu_lim, (N, 1)), dx, du
        if s.uncertainty == "fixed":
            dx = np.tile(s.fixed_delta_x, (N + 1, 1))
            if s.fixed_delta_u is not None:
                du = np.tile(s.fixed_delta_u, (N, 1))
            else:
                sig = np.diag(s.fixed_delta_x ** 2 / self.level_sq)
                du = diag_bounds(input_variances(self._gains, np.broadcast_to(
                    sig, (N + 1, n, n))), self.level_sq)
            return (tighten_box(self._gx, self._gx_lim, dx[1:]),
                    tighten_box(self._gu, self._gu_lim, du), dx, du)
        v = s.meas_noise if meas_cov is None else meas_cov
        if s.tightening == "box":
            # eqs. 3, 7, 8 in one call (compiled when built); Sigma_k only on demand
            # (self._belief.last_sigma()).
            sigma = None
            dx, du, _fast = self._belief.box(sigma0, v, self.level_sq)
        else:
            sigma = self._belief.propagate(sigma0, v)
            dx = box_bounds(sigma, self.level_sq)
            du = diag_bounds(input_variances(self._gains, sigma), self.level_sq)
        if s.tube == "monotone":
            # The propagated covariance can shrink along the horizon (measurement update,
            # contracting A - BK); a plan that uses the looser later bounds sits outside the
            # stage-0 tightened set and eq. 19's projection ratchets it to the limit. The
            # monotone envelope never credits that shrinkage (beyond the paper; BUGS.md #10).
            dx = np.maximum.accumulate(dx, axis=0)
            du = np.maximum.accumulate(np.maximum(du, du[:1]), axis=0)
        elif s.tube == "anchored":
            # The least change that stops the ratchet: the next state (stage 1), which becomes
            # the next cycle's x0, is held to at least the stage-0 bound.
            np.maximum(dx[1], dx[0], out=dx[1])
        if not math.isfinite(dx.sum() + du.sum()):        # (the bounds are >= 0)
            raise np.linalg.LinAlgError("the belief recursion has no finite bound")
        if s.tightening == "box":
            # eq. 9, g~ = g - delta |G|^T (tighten_box with the cached |G|^T)
            gx_t = self._gx_lim[None, :] - dx[1:] @ self._agx_t
            gu_t = self._gu_lim[None, :] - du @ self._agu_t
        else:
            gx_t = tighten_marginal(self._gx, self._gx_lim, sigma[1:], self.level)
            ucov = input_covariances(self._gains, sigma)
            gu_t = tighten_marginal(self._gu, self._gu_lim, ucov, self.level)
            if s.tube != "paper":
                g0 = tighten_marginal(self._gx, self._gx_lim, sigma[:1], self.level)[0]
            if s.tube == "monotone":
                gx_t = self._gx_lim - np.maximum.accumulate(
                    self._gx_lim - np.vstack([g0[None], gx_t]), axis=0)[1:]
                gu_t = self._gu_lim - np.maximum.accumulate(self._gu_lim - gu_t, axis=0)
            elif s.tube == "anchored":
                gx_t[0] = np.minimum(gx_t[0], g0)
            if offset0 is not None:
                gx_t = gx_t - self._offset_margin(offset0)
        return gx_t, gu_t, dx, du

    def _offset_margin(self, offset0):
        """(N, rows) margin of the projection offset (beyond the paper; BUGS.md #15b).

        Eq. 19 moves mu_0 inside the tightened stage-0 set, but the state stays at x0: the
        deviation x - mu starts at e_0 = x0 - mu0 and, under the ancillary law, its mean
        evolves as e_{k+1} = (A - B K_k) e_k. The tube covers the zero-mean part only, so the
        marginal tightening (which has no chi2 margin to hide it) also subtracts
        max(0, g_j^T e_k) from row j at stage k = 1..N. Never credited: a negative term is 0.
        """
        acl = self._belief.acl            # A - B K_k (N, n, n), this model version's
        e = np.asarray(offset0, dtype=float)
        out = np.empty((acl.shape[0], self._gx.shape[0]))
        for k in range(acl.shape[0]):
            e = acl[k] @ e
            out[k] = self._gx @ e
        return np.maximum(out, 0.0)

    # ------------------------------------------------------------ eq. 19
    def _initial_mean(self, x0, g0_tight):
        """mu_0 by eq. 19. Returns (mu0, where) with where in inside|projected|outside|empty."""
        G = self._gx
        if G.shape[0] == 0:
            return x0, "inside"
        gx0 = G @ x0
        tol = self._tol_x   # eps_primal (1 + |g|): rounding is not a violation
        if (gx0 <= g0_tight + tol).all():
            return x0, "inside"
        if not (gx0 <= self._gx_lim + tol).all():
            return x0, "outside"
        if self._box_x is not None:
            lo, hi = self.s.state_constraints._box_from(g0_tight)
            if np.any(lo > hi):
                return x0, "empty"
            return np.clip(x0, lo, hi), "projected"
        return self._project_polytope(x0, g0_tight)

    def _project_polytope(self, x0, g):
        """Euclidean projection onto {G z <= g} (a small QP) for non-box state sets."""
        backend = make_backend("daqp")
        n = x0.shape[0]
        backend.setup(np.eye(n), self._gx)
        sol = backend.solve(-x0, g)
        if not sol.ok:
            return x0, "empty"
        return sol.z, "projected"

    # ------------------------------------------------------------ the cycle
    def step(self, estimate: Estimate, reference, correction: ModelCorrection | None = None,
             input_reference=None) -> ControlResult:
        """One control cycle. Never raises on bad numbers.

        ``reference``: (N', n) absolute states r_1.. (padded/truncated to N).
        ``input_reference``: (N, m) absolute inputs u_0 .. u_{N-1} that carry the model along
        the reference (a feed-forward, e.g. the path's acceleration); the cost is centred on
        them plus the learned compensation u_c. None (or ``settings.feedforward`` False): u*
        at every stage, the paper's cost (DESIGN.md 2.7).
        """
        t0 = time.perf_counter_ns()
        s = self.s
        n, m, N = self.model.n, self.model.m, s.horizon
        self.step_count += 1
        now = self.db.tick()
        self._merge_ready()
        fast = self._fast_step(estimate, reference, correction, input_reference, now, t0)
        if fast is not None:
            return fast
        status, reason = None, ""
        x0 = np.asarray(estimate.x, dtype=float).reshape(-1)
        if x0.shape != (n,) or not math.isfinite(x0.sum()):
            return self._neutral(Status.BAD_ESTIMATE, "state estimate is not a finite "
                                 f"({n},) vector", t0)
        u_star = np.asarray(self.model.nominal_input(x0), dtype=float)
        if not math.isfinite(u_star.sum()):
            return self._neutral(Status.BAD_ESTIMATE, "nominal input is not finite", t0)
        self._u_star_safe = u_star
        cov = np.asarray(estimate.cov, dtype=float)
        problem = (covariance_problem(cov, impl=self.kernel_impl) if cov.shape == (n, n)
                   else f"shape {cov.shape}")
        if problem is not None:
            status, reason = Status.BAD_COVARIANCE, problem
            cov = self._fallback_sigma()
        meas_cov = estimate.meas_cov
        p = s.meas_matrix.shape[0]
        if meas_cov is not None and p == 0:
            meas_cov = None           # no measured rows: nothing for a V to weigh
        if meas_cov is not None:
            meas_cov = np.asarray(meas_cov, dtype=float)
            if meas_cov.shape != (p, p) or covariance_problem(
                    meas_cov, impl=self.kernel_impl) is not None:
                status = status or Status.BAD_COVARIANCE
                reason = reason or "measurement covariance invalid; default used"
                meas_cov = None
        ref = self._reference(reference, x0)
        if ref is None:
            status, reason = status or Status.BAD_REFERENCE, reason or "reference not finite"
            ref = np.tile(x0, (N, 1))  # hold where we are
        if correction is None:
            corr = ModelCorrection.zero(n, m)
        elif (not correction.is_finite() or correction.rho_hat.shape != (n,)
              or correction.u_comp.shape != (m,)):
            status, reason = status or Status.BAD_CORRECTION, reason or "correction ignored"
            corr = ModelCorrection.zero(n, m)
        else:
            corr = correction
        u_ref = self._input_reference(input_reference, u_star, corr.u_comp)
        if u_ref is None:
            status, reason = status or Status.BAD_REFERENCE, reason or "input reference invalid"
            u_ref = np.tile(corr.u_comp, (N, 1))
        # Stage-0 bound -> mu_0 (eq. 19) -> linearize about (mu_0, u*) (sect. 2.3).
        t1 = time.perf_counter_ns()
        if s.uncertainty == "belief":
            if s.tightening == "box":  # eqs. 7, 9 at stage 0 (box_bounds, tighten_box)
                d0 = np.sqrt(self.level_sq * np.maximum(cov.diagonal(), 0.0))
                g0 = self._gx_lim - d0 @ self._agx_t
            else:
                g0 = tighten_marginal(self._gx, self._gx_lim, cov[None], self.level)[0]
        elif s.uncertainty == "fixed":
            g0 = tighten_box(self._gx, self._gx_lim, s.fixed_delta_x[None])[0]
        else:
            g0 = self._gx_lim
        mu0, where = (x0, "inside") if s.controller == "reactive" else \
            self._initial_mean(x0, g0)
        dm = self._model_caches(mu0, u_star)
        offset0 = x0 - mu0 if where == "projected" and s.tightening == "marginal" else None
        try:
            gx_t, gu_t, dx, du = self._bounds(cov, meas_cov, offset0)
        except np.linalg.LinAlgError:
            # The belief recursion has no finite answer (C P C^T + V singular, e.g. zero W,
            # V and P, or a covariance beyond float64's range): an infinite bound would turn
            # the tightened limits into NaN (inf * 0), which a solver reads as no limit. Fly
            # the conservative tube instead, as for an invalid covariance.
            gx_t, gu_t, dx, du = self._fallback_bounds(offset0)
            status = status or Status.BAD_COVARIANCE
            reason = reason or ("belief propagation has no finite bound (C P C^T + V "
                                "singular): the fallback covariance's tube")
        t2 = time.perf_counter_ns()
        c_tilde = dm.c0 + corr.rho_hat                                # eq. 2
        timings = {"bounds_us": (t2 - t1) / 1e3}
        if s.controller == "reactive":
            u_dev = u_ref[0] - self._k_inf @ (mu0 - ref[0])
            u_seq, idx, hit, derived = None, -1, False, False
            st = Status.REACTIVE
        else:
            prob = self._prob
            u_empty = self._width_u is not None and (gu_t @ self._width_u).min() < 0
            if u_empty:
                # Input uncertainty leaves no admissible input: plan within the nominal input
                # box (the applied command is saturated to it anyway) and report it.
                gu_t = np.tile(self._gu_lim, (N, 1))
            h, gamma = prob.vectors(c_tilde, ref - mu0, u_ref, gx_t, gu_t, mu0, u_star)
            self.last_qp = (h, gamma)
            t3 = time.perf_counter_ns()
            timings["build_us"] = (t3 - t2) / 1e3
            hit = derived = False
            idx = -1
            u_seq = None
            # (the input rows were just tested: u_empty; only the state rows are left)
            empty = where == "empty" or u_empty or self._limits_empty(gx_t, None)
            if s.controller == "experience" and where != "outside" and not empty:
                q = self.db.query(h, gamma, now)
                timings["query_us"] = (time.perf_counter_ns() - t3) / 1e3
                if q.hit:
                    hit, derived, idx, u_seq = True, q.derived, q.entry_id, q.u
                    self.stats["hits"] += 1
                    self.stats["derived"] += int(derived)
                    st = Status.OK
                else:
                    self.stats["misses"] += 1
                    self._request(prob, h, gamma)
            if u_seq is None:
                t4 = time.perf_counter_ns()
                u_seq, relaxed = self._soft_solve(c_tilde, ref, u_ref, gx_t, gu_t, mu0, u_star,
                                                  h, gamma, where in ("inside", "projected")
                                                  and not empty)
                empty = empty or relaxed
                timings["intermediate_us"] = (time.perf_counter_ns() - t4) / 1e3
                if u_seq is None:
                    return self._neutral(Status.SOLVER_FAILED, "online QP failed", t0, mu0,
                                         dx, du)
                st = (Status.ONLINE_QP if s.controller == "online-qp" else
                      Status.RECOVERY if where == "outside" else
                      Status.TIGHTENED_EMPTY if empty else Status.INTERMEDIATE)
                if st in (Status.RECOVERY, Status.TIGHTENED_EMPTY):
                    reason = reason or ("state outside the nominal set" if where == "outside"
                                        else "tightened set is empty")
            u_dev = u_seq[:m]
        # Applied command: u_0 + u* - K_0 (x0 - mu0) (DESIGN.md 2.10), saturated to the box.
        u_app = u_dev + u_star
        if mu0 is not x0:  # (x0 - mu0 = 0 otherwise: the same command without the product)
            u_app -= self._gains[0] @ (x0 - mu0)
        u_app, sat = self._saturate(u_app)
        if not math.isfinite(u_app.sum()):
            return self._neutral(Status.SOLVER_FAILED, "non-finite command", t0, mu0, dx, du)
        if status is not None and st in GOOD:
            st = status
        self._after_step()
        timings["step_us"] = (time.perf_counter_ns() - t0) / 1e3
        return ControlResult(st, reason, u_app, mu0, dx, du, idx, hit, derived, sat, u_seq,
                             timings)

    # ------------------------------------------------------------ compiled hit path
    def _fast_inputs(self, estimate, reference, correction, input_reference):
        """(hit path, its leading arguments) when the compiled hit path takes this cycle:
        plain float64 arrays of the right shapes and a valid measurement noise; else None."""
        if not self.use_hit_path:
            return None
        hp = self._hit_path
        if hp is None or hp.version != self._ver or hp.prob is not self._prob:
            if self._ver is None or HitPath.why_not(self) is not None:
                return None
            hp = self._hit_path = HitPath(self)
        # (the kernel refuses, code -8, an array that is not a C-contiguous float64 of its
        # shape: the numpy step then takes the cycle)
        x0, cov = estimate.x, estimate.cov
        v = estimate.meas_cov
        p = self.s.meas_matrix.shape[0]
        if v is None or p == 0:       # (no measured rows: nothing for a V to weigh)
            v = self.s.meas_noise
        elif v is not self._v_checked:
            if not _plain(v, (p, p)) or kernels.compiled.covariance_check(v, p, 1e-9,
                                                                          1e-12) != 0:
                return None
            if not v.flags.writeable:     # a read-only V cannot change: checked once
                self._v_checked = v
        if correction is None:
            rho, u_comp = hp.zero_rho, hp.zero_u
        else:
            rho, u_comp = correction.rho_hat, correction.u_comp
        u_star = self.model.nominal_input(x0)
        if input_reference is None or not self.s.feedforward:
            u_ff, shift = hp.zero_ff, hp.zero_u       # u_c at every stage
        else:
            u_ff, shift = input_reference, u_star     # the kernel forms u_ff - u* + u_c
        return hp, (v, x0, cov, reference, rho, u_ff, shift, u_comp, u_star)

    _v_checked = None   # the last read-only measurement noise V that passed the check

    def _fast_step(self, estimate, reference, correction, input_reference, now, t0
                   ) -> ControlResult | None:
        """The cycle through the compiled hit path (``control.hit_path``) when it takes the
        inputs and a candidate controller is optimal; None otherwise (the numpy step then
        runs, from scratch)."""
        got = self._fast_inputs(estimate, reference, correction, input_reference)
        pred, self._pred_id = self._pred_id, -1
        if got is None:
            return None
        hp, args = got
        db = self.db
        t1 = time.perf_counter_ns()
        code, eid, _lam, a = hp.run(*args, self._hit_candidates(pred),
                                   (db.eps_primal, db.eps_dual))
        if code != 0:
            return None
        t2 = time.perf_counter_ns()
        self._u_star_safe = args[-1]
        db.touch(db.get(eid), now)
        self.stats["hits"] += 1
        self.stats["compiled_hits"] += 1
        self.last_qp = (a["h"], a["gamma"])
        self._after_step()
        return ControlResult(Status.OK, "", a["u_app"], a["mu0"], a["dx"], a["du"], eid, True,
                             False, a["saturated"], a["u_seq"],
                             {"hit_path_us": (t2 - t1) / 1e3, "query_us": (t2 - t1) / 1e3,
                              "step_us": (time.perf_counter_ns() - t0) / 1e3})

    def _hit_candidates(self, first: int = -1):
        """[(entry id, factors)] the database tries first, in its order: the last hit, then
        its time-shifted sets while they are stored (one that is not stored would be derived,
        which the numpy step does); ``first`` (a looked-ahead entry, see ``prepare_next``)
        before them. The ids are cached per (last hit, table revision, model version)."""
        db = self.db
        last = db.get(db.last_hit)
        ids = []
        if last is not None:
            key = (last.id, db.changes, self._ver)
            if key != self._cand_key:
                ids = [last.id]
                for keep_tail in (True, False):
                    eid = db.find(self._prob.shift_rows(last.active, keep_tail))
                    if eid < 0:
                        break
                    ids.append(eid)
                self._cand_ids, self._cand_key = ids, key
            ids = self._cand_ids
        if first >= 0 and db.get(first) is not None and first not in ids:
            ids = [first, *ids]
        return [(eid, db.factors(eid)) for eid in ids]

    def predict(self, x, u, correction: ModelCorrection | None = None) -> np.ndarray:
        """The model's (incl. the learned rho^, eq. 2) one-period prediction of x (n,)."""
        x_next = self.disc.predict(np.asarray(x, dtype=float), np.asarray(u, dtype=float))
        if correction is not None and correction.rho_hat.shape == x_next.shape:
            x_next = x_next + correction.rho_hat
        return x_next

    def prepare_next(self, estimate: Estimate | None = None, reference=None,
                     correction: ModelCorrection | None = None, input_reference=None) -> None:
        """Off the latency path (after the setpoint is sent): the next cycle's candidate
        controllers and their factors, cached for the compiled hit path.

        With a prediction of the next cycle (its ``estimate``, e.g. ``predict`` of this one,
        ``reference``, ``correction`` and ``input_reference``) it also looks ahead: when none
        of the candidates is optimal for the predicted QP, the controller the database finds
        for it (stored now if it is a derived set, as the query would store it) is tried
        first next cycle. What is
        applied is always verified against the actual QP; the look-ahead only decides which
        optimal controller is found without a table scan on the latency path (beyond the
        paper: the QP is strictly convex, so every optimal set gives the same command).
        """
        if self._ver is None or self._hit_path is None:
            return
        cands = self._hit_candidates()
        if estimate is None:
            return
        got = self._fast_inputs(estimate, reference, correction, input_reference)
        if got is None:
            return
        hp, args = got
        db = self.db
        code, _eid, _lam, a = hp.run(*args, cands, (db.eps_primal, db.eps_dual))
        if code != 1:
            return                  # a candidate covers it, or nothing to look ahead at
        eid, derived = db.find_optimal(a["h"], a["gamma"])
        if eid < 0 and derived is not None:
            eid, _ = db.add(derived, db.clock)
            self.stats["looked_ahead"] += 1
            self._hit_candidates()      # the table changed: re-warm the cache
        self._pred_id = eid

    def _reference(self, reference, x0):
        n, N = self.model.n, self.s.horizon
        try:
            ref = np.asarray(reference, dtype=float)
        except (TypeError, ValueError):
            return None
        if ref.ndim == 1 and ref.shape[0] == n:
            ref = ref[None, :]
        if ref.ndim != 2 or ref.shape[1] != n or ref.shape[0] == 0:
            return None
        if not np.isfinite(ref).all():
            return None
        if ref.shape[0] < N:
            ref = np.vstack([ref, np.repeat(ref[-1:], N - ref.shape[0], axis=0)])
        return ref[:N]

    def _input_reference(self, input_reference, u_star, u_comp):
        """(N, m) per-stage input reference in deviations from u* (the feed-forward minus u*,
        plus the compensation u_c), or None when ``input_reference`` is not a finite (N, m)
        array. The compiled hit path forms the same in its kernel."""
        N, m = self.s.horizon, self.model.m
        if input_reference is None or not self.s.feedforward:
            return np.tile(u_comp, (N, 1))
        try:
            u = np.asarray(input_reference, dtype=float)
        except (TypeError, ValueError):
            return None
        if u.shape != (N, m) or not np.isfinite(u).all():
            return None
        return u - u_star + u_comp

    @staticmethod
    def _width_matrix(poly):
        """(rows, pairs) matrix D with (limits @ D)_p = upper_p - lower_p for box pairs."""
        pairs = poly.box_pairs(partial=True)
        if pairs is None:
            return None
        up, cu, lo, cl = pairs
        d = np.zeros((poly.rows, up.shape[0]))
        d[up, np.arange(up.shape[0])] = 1.0 / cu
        d[lo, np.arange(up.shape[0])] -= 1.0 / cl
        return d

    def _limits_empty(self, gx_t, gu_t) -> bool:
        """Some stage's tightened box has a lower limit above its upper limit."""
        for width, lim in ((self._width_x, gx_t), (self._width_u, gu_t)):
            if width is not None and lim is not None and (lim @ width).min() < 0:
                return True
        return False

    def _soft_solve(self, c_tilde, ref, u_ref, gx_t, gu_t, mu0, u_star, h_full, gam_full,
                    hard_first: bool):
        """R-MPC's online solve or the intermediate controller (Alg. 1 line 17).

        The intermediate controller first tries the hard tightened QP (an L1 slack penalty
        is exact only while it exceeds the hard problem's multipliers, which grow with the
        tracking error: BUGS.md #14), then the slack-softened one; if that fails too (an
        empty tightened input set of a non-box polytope), once more within the nominal input
        set. Returns (u (N m,) or None, relaxed_inputs)."""
        s = self.s
        if s.controller == "online-qp":
            prob = self._prob
        else:
            prob = self._prob_i
        ni = prob.N
        if s.controller == "online-qp":
            h, gamma = h_full, gam_full
        else:
            h, gamma = prob.vectors(c_tilde, ref[:ni] - mu0, u_ref[:ni], gx_t[:ni], gu_t[:ni],
                                    mu0, u_star)
            if hard_first:
                self._hard_i.setup(prob.H, prob.Gamma, key=("hard", self._ver))
                sol = self._hard_i.solve(h, gamma)
                if sol.ok and np.isfinite(sol.z).all():
                    return sol.z[: prob.nu], False
        nxr = prob.N * prob.rx
        for relaxed in (False, True):
            if relaxed:
                h, gamma = prob.vectors(c_tilde, ref[:ni] - mu0, u_ref[:ni], gx_t[:ni],
                                        np.tile(self._gu_lim, (ni, 1)), mu0, u_star)
            sol = self._online.solve(np.concatenate([h, self._slack_h]),
                                     np.concatenate([gamma, np.zeros(nxr)]))
            if sol.ok and np.isfinite(sol.z).all():
                return sol.z[: prob.nu], relaxed
        return None, False

    def _saturate(self, u):
        if self._sat is not None:
            lo, hi = self._sat
            uc = np.minimum(np.maximum(u, lo), hi)
            return uc, bool((uc != u).any())
        return u, False

    def _neutral(self, status, reason, t0, mu0=None, dx=None, du=None) -> ControlResult:
        n, m, N = self.model.n, self.model.m, self.s.horizon
        u, _ = self._saturate(np.array(self._u_star_safe, dtype=float))
        if not np.all(np.isfinite(u)):
            u = np.zeros(m)
        return ControlResult(
            status, reason, u, np.zeros(n) if mu0 is None else mu0,
            np.zeros((N + 1, n)) if dx is None else dx, np.zeros((N, m)) if du is None else du,
            timings_us={"step_us": (time.perf_counter_ns() - t0) / 1e3})

    # ------------------------------------------------------------ new controllers
    def _request(self, prob, h, gamma):
        if len(self._pending) >= self.s.max_pending:
            self._pending.popleft()
            self.stats["dropped_requests"] += 1
        self._pending.append(SolveRequest(self.step_count, self._ver, prob.H, prob.Gamma,
                                          h.copy(), gamma.copy(), prob))

    def _new_database(self) -> ExperienceDatabase:
        s = self.s
        return ExperienceDatabase(s.capacity, s.eps_primal, s.eps_dual,
                                  max_primal_checks=s.max_primal_checks,
                                  repair_iterations=s.repair_iterations)

    def warm_up(self, x: np.ndarray, cov: np.ndarray, meas_cov=None) -> list[SolveRequest]:
        """Before flying: what the first cycles would otherwise build on the latency path (the
        model caches: LQR, DARE, condensed QPs, belief products; the compiled hit path; the
        QP backends' first solve; the loaded database's factors), by one cycle at state ``x``
        (n,) holding its position, flown against a scratch database. Nothing of it is
        kept but the caches: the database, statistics and pending solves are as before.
        Returns that cycle's solve requests (to warm a worker's solver with)."""
        keep = (self.db, dict(self.stats), self.step_count, self.last_qp, self._u_star_safe)
        self.db = self._new_database()
        requests = []
        try:
            x = np.asarray(x, dtype=float)
            self.step(Estimate(x, cov, meas_cov), np.tile(x, (self.s.horizon, 1)))
            requests = self.take_requests()
            if requests:
                self._solver.solve(requests[0])
        finally:
            self.db, self.stats, self.step_count, self.last_qp, self._u_star_safe = keep
            self._pending.clear()
            self._cand_key, self._pred_id = None, -1
        if self._ver is not None:
            self.db.set_problem(self._prob)
            self.db.prepare()
            if self.use_hit_path and HitPath.why_not(self) is None:
                self._hit_path = HitPath(self)
        return requests

    def take_requests(self) -> list[SolveRequest]:
        """Hand the pending solves to a worker (solve_mode='worker')."""
        out = list(self._pending)
        self._pending.clear()
        return out

    def make_solver(self) -> Solver:
        """A solver with its own workspace, for a worker thread or process."""
        return Solver(self.s.solver_backend, self.s.active_tol)

    def _after_step(self):
        mode = self.s.solve_mode
        if mode == "worker" or not self._pending:
            return
        for req in self.take_requests():
            res = self._solver.solve(req)
            if mode == "inline":
                self.merge(res)
            else:
                self._ready.append((req.step + self.s.solve_delay_steps, res))

    def _merge_ready(self):
        while self._ready and self._ready[0][0] < self.step_count:
            self.merge(self._ready.popleft()[1])

    def merge(self, result: SolveResult) -> int:
        """Store a solved active set after re-checking it (Alg. 1 lines 20-23).

        Returns the new entry id, or -1 when it was rejected (failed solve, dependent rows
        that do not reduce to an optimal independent set, stale model version)."""
        if not result.ok:
            self.stats["solve_failed"] += 1
            return -1
        req = result.request
        # Active sets are row indices: their meaning does not depend on the model version, so
        # a result solved for an older linearization is verified against its own problem and
        # stored; queries re-verify every entry against the current problem anyway.
        prob = req.problem if req.problem is not None else self._prob
        active = result.active
        z = prob.P_unc @ req.h
        u_unc, r = z[: prob.nu], z[prob.nu:] - req.gamma
        if not self.db.is_independent(active):
            active = self.db.independent_subset(active, result.lam[list(active)])
        ok, _u, _lam = self.db.check_set(active, u_unc, r, prob)
        if not ok:
            self.stats["rejected"] += 1
            return -1
        eid, why = self.db.add(active, self.db.clock)
        if eid >= 0 and why == "added":
            self.stats["added"] += 1
        return eid
