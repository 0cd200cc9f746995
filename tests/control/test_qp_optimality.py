"""Acceptance point 1 and 9: every database hit is the QP optimum (quadprog reference, 1e-7).

Tolerance: |u_hit - u_quadprog|_inf <= 1e-7 * max(1, |u_quadprog|_inf) (``_ctl.U_TOL``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from repc_companion.control.condensed import CondensedProblem
from repc_companion.control.database import ExperienceDatabase
from repc_companion.control.discretize import rk4_with_jacobians
from repc_companion.control.robust_epc import Estimate, RobustEPC, Status
from repc_companion.control.solver_jobs import Solver, SolveRequest
from repc_companion.control.tube import chi2_quantile
from repc_companion.vehicle import SKID_STEER_50KG, SkidSteer

from ._ctl import (
    G_M_S2,
    assert_u_close,
    belief_recursion,
    double_integrator_ab,
    independent_condensed,
    qp_reference,
    quad_model,
    quad_settings,
    quad_tighten,
    riccati_gains,
)

HYP = dict(derandomize=True, deadline=None,
           suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


# ---------------------------------------------------------------- the problem family
class Family:
    """Per-axis double integrator (dt = 0.1) with velocity, optional position and input boxes.

    Rows of Gx: v <= vmax, -v <= vmax, [p <= pmax], [duplicate v <= vmax, parallel 2v <= 2vmax].
    """

    def __init__(self, rng, horizon, pos_bound, duplicate_rows, dt=0.1):
        self.rng = rng
        self.N = horizon
        self.dt = dt
        self.a, self.b = double_integrator_ab(dt)
        self.vmax = float(rng.uniform(0.5, 2.0))
        self.umax = float(rng.uniform(1.0, 3.0))
        self.pmax = float(rng.uniform(1.0, 4.0)) if pos_bound else None
        gx = [[0.0, 1.0], [0.0, -1.0]]
        lx = [self.vmax, self.vmax]
        if self.pmax is not None:
            gx.append([1.0, 0.0])
            lx.append(self.pmax)
        if duplicate_rows:
            gx += [[0.0, 1.0], [0.0, 2.0]]
            lx += [self.vmax, 2 * self.vmax]
        self.gx, self.lx = np.array(gx), np.array(lx)
        self.gu, self.lu = np.array([[1.0], [-1.0]]), np.array([self.umax, self.umax])
        self.q = np.diag([rng.uniform(1, 20), rng.uniform(0.1, 2)])
        self.r = np.array([[rng.uniform(0.01, 1.0)]])
        self.prob = CondensedProblem(self.a, self.b, self.q, self.r, self.q, horizon,
                                     self.gx, self.gu)

    def draw(self):
        """One QP of the family: (h, gamma, description)."""
        rng, N = self.rng, self.N
        pmax = self.pmax if self.pmax is not None else 5.0
        x0 = np.array([rng.uniform(-3.0, pmax - 0.5), rng.uniform(-0.8, 0.8) * self.vmax])
        side = rng.choice([-1.0, 1.0])
        ref = np.zeros((N, 2))
        ref[:, 0] = side * rng.uniform(0.0, 8.0)
        ref[:, 1] = side * rng.uniform(0.0, 3.0) * self.vmax
        d = rng.uniform(-0.3, 0.3) * self.umax            # acceleration disturbance
        c_tilde = self.a @ x0 - x0 + self.b[:, 0] * d      # model constant incl. rho^
        u_c = np.array([-d]) if rng.random() < 0.5 else np.zeros(1)
        grow = np.cumsum(rng.uniform(0.0, 0.04, size=N))
        dx = np.outer(grow, rng.uniform(0.0, 1.0, size=2)) * self.vmax
        du = np.outer(grow, rng.uniform(0.0, 1.0, size=1)) * self.umax
        gx_t = self.lx[None] - dx @ np.abs(self.gx).T
        gu_t = self.lu[None] - du @ np.abs(self.gu).T
        h, gamma = self.prob.vectors(c_tilde, ref - x0, u_c, gx_t, gu_t, x0, np.zeros(1))
        return h, gamma


def _reference_or_none(prob, h, gamma):
    try:
        return qp_reference(prob.H, h, prob.Gamma, gamma)
    except ValueError:  # quadprog: infeasible
        return None


def _daqp_active(prob, h, gamma, db):
    res = Solver("daqp").solve(SolveRequest(0, 0, prob.H, prob.Gamma, h, gamma))
    assert res.ok, res.status
    active = res.active
    if not db.is_independent(active):
        active = db.independent_subset(active, res.lam[list(active)])
    return active, res


def _kinds(prob, active):
    """Which bound kinds an active set contains: state/input x upper/lower."""
    out = set()
    for i in active:
        kind = "x" if prob.row_kind[i] == 0 else "u"
        row = prob.gx[prob.row_local[i]] if kind == "x" else prob.gu[prob.row_local[i]]
        out.add(kind + ("+" if row.sum() > 0 else "-"))
    return out


def _exercise_family(fam: Family, n_train: int, n_other: int, stats: dict, repair: int = 0):
    prob = fam.prob
    db = ExperienceDatabase(capacity=64, repair_iterations=repair)
    db.set_problem(prob)
    trained = []
    for _ in range(n_train):
        h, gamma = fam.draw()
        u_ref = _reference_or_none(prob, h, gamma)
        if u_ref is None:
            continue
        active, _res = _daqp_active(prob, h, gamma, db)
        stats["kinds"] |= _kinds(prob, active)
        eid, why = db.add(active, now=float(len(trained)))
        assert eid >= 0, why
        # The very QP whose active set was just stored must hit, with quadprog's optimum.
        q = db.query(h, gamma, now=100.0)
        assert q.hit, f"re-query of a stored active set {active} missed"
        assert_u_close(q.u, u_ref, "re-query")
        stats["hits"] += 1
        trained.append((h, gamma))
    # Perturbed copies of the stored QPs and fresh QPs of the same family.
    queries = []
    for h, gamma in trained:
        for scale in (1e-9, 1e-6, 1e-3):
            queries.append((h + scale * fam.rng.normal(size=h.shape) * max(1, np.abs(h).max()),
                            gamma + scale * fam.rng.normal(size=gamma.shape)))
    queries += [fam.draw() for _ in range(n_other)]
    for h, gamma in queries:
        q = db.query(h, gamma, now=200.0)
        if not q.hit:
            stats["misses"] += 1
            continue
        u_ref = _reference_or_none(prob, h, gamma)
        assert u_ref is not None, "a hit on an infeasible QP"
        assert_u_close(q.u, u_ref, "perturbed/family query")
        stats["hits"] += 1
        stats["other_hits"] += 1
    return trained


@settings(max_examples=170, **HYP)
@given(seed=st.integers(0, 2**32 - 1), horizon=st.sampled_from([5, 6, 8, 10]),
       pos_bound=st.booleans(), dup=st.booleans(), repair=st.sampled_from([0, 4, 12]))
def test_hits_equal_quadprog_small_horizon(seed, horizon, pos_bound, dup, repair):
    """Database hits (plain scan, time shift and, with ``repair`` > 0, the active-set repair
    from the last hit) equal quadprog on stored, perturbed and other QPs of the family."""
    stats = {"hits": 0, "misses": 0, "other_hits": 0, "kinds": set()}
    fam = Family(np.random.default_rng(seed), horizon, pos_bound, dup)
    trained = _exercise_family(fam, n_train=4, n_other=6, stats=stats, repair=repair)
    assume(trained)
    _POWER["hits"] += stats["hits"]
    _POWER["other_hits"] += stats["other_hits"]
    _POWER["kinds"] |= stats["kinds"]
    _POWER["examples"] += 1


@settings(max_examples=30, **HYP)
@given(seed=st.integers(0, 2**32 - 1), pos_bound=st.booleans())
def test_hits_equal_quadprog_horizon_25(seed, pos_bound):
    stats = {"hits": 0, "misses": 0, "other_hits": 0, "kinds": set()}
    fam = Family(np.random.default_rng(seed), 25, pos_bound, False)
    trained = _exercise_family(fam, n_train=3, n_other=4, stats=stats, repair=4)
    assume(trained)
    _POWER["hits"] += stats["hits"]
    _POWER["kinds"] |= stats["kinds"]
    _POWER["examples"] += 1


_POWER = {"hits": 0, "other_hits": 0, "kinds": set(), "examples": 0}


def test_family_generator_covers_all_bound_kinds():
    """The family used above really produces active upper and lower state and input bounds
    (checked on 60 fixed seeds so that this holds independently of test order)."""
    kinds = set()
    for seed in range(60):
        fam = Family(np.random.default_rng(seed), 8, seed % 2 == 0, False)
        db = ExperienceDatabase()
        db.set_problem(fam.prob)
        for _ in range(3):
            h, gamma = fam.draw()
            if _reference_or_none(fam.prob, h, gamma) is None:
                continue
            kinds |= _kinds(fam.prob, _daqp_active(fam.prob, h, gamma, db)[0])
    assert kinds == {"x+", "x-", "u+", "u-"}, kinds


def test_family_runs_had_power():
    """Runs after the hypothesis tests in this module (file order): they must have checked
    a meaningful number of hits, including hits on QPs other than the stored ones."""
    if _POWER["examples"] == 0:
        pytest.skip("hypothesis tests of this module not run in this session")
    assert _POWER["examples"] >= 150, _POWER
    assert _POWER["hits"] >= 600, _POWER
    assert _POWER["other_hits"] >= 100, _POWER


# ---------------------------------------------------------------- degenerate cases
@settings(max_examples=40, **HYP)
@given(seed=st.integers(0, 2**32 - 1), horizon=st.sampled_from([4, 6, 10]))
def test_weakly_active_unconstrained_optimum_on_bound(seed, horizon):
    """The unconstrained optimum lies exactly on one (or two) bounds: zero multipliers.
    Entries {}, {j}, {j, k} are all optimal and all give quadprog's answer."""
    rng = np.random.default_rng(seed)
    fam = Family(rng, horizon, False, False)
    prob = fam.prob
    h, _ = fam.draw()
    u_unc = -np.linalg.solve(prob.H, h)
    gamma = prob.Gamma @ u_unc + rng.uniform(0.1, 1.0, size=prob.rows)
    j, k = rng.choice(prob.rows, size=2, replace=False)
    gamma[j] = prob.Gamma[j] @ u_unc
    u_ref = qp_reference(prob.H, h, prob.Gamma, gamma)
    np.testing.assert_allclose(u_ref, u_unc, atol=1e-9)
    for active in ((), (int(j),)):
        db = ExperienceDatabase()
        db.set_problem(prob)
        assert db.add(active, 0.0)[0] >= 0
        q = db.query(h, gamma, 1.0)
        assert q.hit, f"weakly active set {active} should be optimal"
        assert_u_close(q.u, u_ref, f"weakly active {active}")
    gamma2 = gamma.copy()
    gamma2[k] = prob.Gamma[k] @ u_unc
    db = ExperienceDatabase()
    db.set_problem(prob)
    eid, _why = db.add((int(j), int(k)), 0.0)
    if eid >= 0:
        q = db.query(h, gamma2, 1.0)
        assert q.hit
        assert_u_close(q.u, qp_reference(prob.H, h, prob.Gamma, gamma2), "two weak rows")


@settings(max_examples=40, **HYP)
@given(seed=st.integers(0, 2**32 - 1), horizon=st.sampled_from([5, 8]))
def test_degenerate_vertex_extra_weakly_active_row(seed, horizon):
    """A constrained optimum with one more row made exactly active (zero multiplier):
    both the solver's set a and a + {i} are optimal entries and equal quadprog."""
    rng = np.random.default_rng(seed)
    fam = Family(rng, horizon, True, False)
    prob = fam.prob
    h, gamma = fam.draw()
    u_ref = _reference_or_none(prob, h, gamma)
    assume(u_ref is not None)
    db = ExperienceDatabase()
    db.set_problem(prob)
    active, _ = _daqp_active(prob, h, gamma, db)
    assume(len(active) >= 1)
    slack = gamma - prob.Gamma @ u_ref
    inactive = [i for i in range(prob.rows) if i not in active and slack[i] > 1e-6]
    assume(inactive)
    i = int(rng.choice(inactive))
    gamma2 = gamma.copy()
    gamma2[i] = prob.Gamma[i] @ u_ref
    u_ref2 = qp_reference(prob.H, h, prob.Gamma, gamma2)
    np.testing.assert_allclose(u_ref2, u_ref, atol=1e-8)
    for cand in (tuple(active), tuple(sorted((*active, i)))):
        db = ExperienceDatabase()
        db.set_problem(prob)
        eid, why = db.add(cand, 0.0)
        if eid < 0:
            assert why == "linearly dependent active rows"
            continue
        q = db.query(h, gamma2, 1.0)
        assert q.hit, f"degenerate set {cand} should be optimal"
        assert_u_close(q.u, u_ref2, f"degenerate {cand}")


@settings(max_examples=30, **HYP)
@given(seed=st.integers(0, 2**32 - 1))
def test_duplicate_and_parallel_rows(seed):
    """Gx holds v <= vmax three times (once scaled by 2): a set with two copies is dependent
    (rejected with a reason), its independent subset is optimal and equals quadprog."""
    rng = np.random.default_rng(seed)
    fam = Family(rng, 6, False, True)
    prob = fam.prob
    db = ExperienceDatabase()
    db.set_problem(prob)
    # Push the velocity against its upper bound.
    x0 = np.array([0.0, 0.9 * fam.vmax])
    ref = np.tile([20.0, 3 * fam.vmax], (prob.N, 1))
    zeros_x = np.zeros((prob.N, fam.gx.shape[0]))
    h, gamma = prob.vectors(fam.a @ x0 - x0, ref - x0, np.zeros(1), fam.lx[None] + zeros_x,
                            np.tile(fam.lu, (prob.N, 1)), x0, np.zeros(1))
    u_ref = qp_reference(prob.H, h, prob.Gamma, gamma)
    v_rows = [k * prob.rx + j for k in range(prob.N) for j in (0, 2, 3)]
    tight = [i for i in v_rows if abs(prob.Gamma[i] @ u_ref - gamma[i]) < 1e-9]
    assert len(tight) >= 3, "the velocity bound should be active with its copies"
    stage = prob.row_stage[tight[0]]
    copies = tuple(i for i in tight if prob.row_stage[i] == stage)
    assert len(copies) == 3
    eid, why = db.add(copies, 0.0)
    assert eid == -1 and why == "linearly dependent active rows"
    res = Solver("daqp").solve(SolveRequest(0, 0, prob.H, prob.Gamma, h, gamma))
    sub = db.independent_subset(res.active, res.lam[list(res.active)])
    assert db.is_independent(sub)
    # No stage keeps two copies of the velocity half-plane.
    for k in range(prob.N):
        assert len([i for i in sub if prob.row_stage[i] == k and prob.row_kind[i] == 0
                    and prob.row_local[i] in (0, 2, 3)]) <= 1
    eid, why = db.add(sub, 0.0)
    assert eid >= 0, why
    q = db.query(h, gamma, 1.0)
    assert q.hit
    assert_u_close(q.u, u_ref, "duplicate rows")


# ---------------------------------------------------------------- the facade in a loop
def _quad_expected(settings, res, x0, ref):
    """Independent (H, h, Gamma, gamma) of the cycle that produced ``res``."""
    dt, N = settings.dt_s, settings.horizon
    a, b = double_integrator_ab(dt, 3)
    e = np.concatenate([[0, 0, 0.5 * G_M_S2 * dt * dt], [0, 0, G_M_S2 * dt]])
    u_star = np.array([0.0, 0.0, -G_M_S2])
    mu0 = res.mu0
    c_tilde = a @ mu0 + b @ u_star + e - mu0
    gx_t, gu_t = quad_tighten(settings, res.delta_x, res.delta_u)
    return independent_condensed(a, b, c_tilde, settings.q, settings.r, settings.q, N,
                                 settings.state_constraints.G, gx_t,
                                 settings.input_constraints.G, gu_t, mu0, u_star, ref,
                                 np.zeros(3)), (a, b, e, u_star)


@pytest.mark.parametrize("tube", ["paper", "monotone"])
def test_facade_closed_loop_hits_equal_quadprog(tube):
    """Robust EPC (product settings, N = 25) flies a 3 m step with a 1 m/s velocity box and
    noisy dynamics; every hit's u_sequence equals quadprog on the independently rebuilt QP,
    and the reported delta_x equals the independent belief recursion (eqs. 3, 7) - for the
    monotone tube (default) its running maximum over the stages."""
    s = quad_settings(meas_matrix=np.hstack([np.eye(3), np.zeros((3, 3))]), meas_noise=1e-4,
                      tube=tube)
    ctrl = RobustEPC(quad_model(), s)
    rng = np.random.default_rng(7)
    cov = np.diag([1e-4, 1e-4, 1e-4, 4e-4, 4e-4, 4e-4])
    level = chi2_quantile(s.alpha, 6)
    x = np.zeros(6)
    hits = 0
    statuses = set()
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.concatenate([[0, 0, 0.5 * G_M_S2 * s.dt_s**2], [0, 0, G_M_S2 * s.dt_s]])
    gains = riccati_gains(a, b, s.q, s.r, s.horizon)
    sig = belief_recursion([a - b @ k for k in gains], cov, s.process_noise, s.meas_matrix,
                           s.meas_noise)
    dx_expected = np.sqrt(level * np.diagonal(sig, axis1=1, axis2=2))
    if tube == "monotone":
        dx_expected = np.maximum.accumulate(dx_expected, axis=0)
    for step in range(160):
        target = np.array([3.0, -2.0, -1.0]) if step < 100 else np.zeros(3)
        ref = np.tile(np.concatenate([target, np.zeros(3)]), (s.horizon, 1))
        res = ctrl.step(Estimate(x, cov), ref)
        statuses.add(res.status)
        assert np.all(np.isfinite(res.u_applied))
        np.testing.assert_allclose(res.delta_x, dx_expected, rtol=1e-8, atol=1e-12)
        if res.hit:
            (H, h, Gam, gam), _ = _quad_expected(s, res, x, ref)
            assert_u_close(res.u_sequence, qp_reference(H, h, Gam, gam), f"step {step}")
            hits += 1
        x = a @ x + b @ res.u_applied + e + rng.normal(size=6) * np.sqrt(1e-7)
    assert hits >= 100, (hits, ctrl.stats)
    assert Status.OK in statuses and Status.INTERMEDIATE in statuses


# ---------------------------------------------------------------- skid-steer (point 9)
def _skid_settings(**kw):
    from repc_companion.control.constraints import Polytope
    from repc_companion.control.settings import EPCSettings

    model = SkidSteer(SKID_STEER_50KG)
    gv, lv = model.longitudinal_velocity_rows(-0.4, 0.4)
    gw, lw = model.yaw_rate_rows(-0.3, 0.3)
    sc = Polytope(np.vstack([gv, gw]), np.concatenate([lv, lw]))
    ic = Polytope.box(2, {0: (-0.5, 0.5), 1: (-0.4, 0.4)})
    base = dict(q=[10.0, 10.0, 1.0, 0.0, 0.0], r=0.1, horizon=10, dt_s=0.02,
                process_noise=1e-8, alpha=0.05, meas_noise=1e-6)
    base.update(kw)
    return model, EPCSettings(5, 2, sc, ic, **base)


@pytest.mark.parametrize("solve_mode,delay", [("inline", 0), ("delayed", 2)])
def test_skid_steer_closed_loop_hits_equal_quadprog(solve_mode, delay):
    """The nonlinear skid-steer, relinearized by RK4 every cycle, N = 10: it drives to a goal
    under velocity/yaw-rate limits and every hit equals quadprog on the rebuilt QP (also when
    the entries were solved off the path for an older linearization)."""
    model, s = _skid_settings(solve_mode=solve_mode, solve_delay_steps=delay)
    ctrl = RobustEPC(model, s)
    x = np.zeros(5)
    cov = 1e-6 * np.eye(5)
    hits = 0
    active_seen = False
    for step in range(150):
        goal = np.array([2.0, 1.0, 0.0, 0.0, 0.0])
        ref = np.tile(goal, (s.horizon, 1))
        res = ctrl.step(Estimate(x, cov), ref)
        assert np.all(np.isfinite(res.u_applied))
        if res.hit:
            u_star = model.body_velocity(x)
            x_next, a, b = rk4_with_jacobians(model, res.mu0, u_star, s.dt_s)
            c_tilde = x_next - res.mu0
            gx_t, gu_t = quad_tighten(s, res.delta_x, res.delta_u)
            H, h, Gam, gam = independent_condensed(
                a, b, c_tilde, s.q, s.r, s.q, s.horizon, s.state_constraints.G, gx_t,
                s.input_constraints.G, gu_t, res.mu0, u_star, ref, np.zeros(2))
            u_ref = qp_reference(H, h, Gam, gam)
            assert_u_close(res.u_sequence, u_ref, f"skid step {step}")
            active_seen |= bool(np.any(Gam @ u_ref >= gam - 1e-9))
            hits += 1
        x = rk4_with_jacobians(model, x, res.u_applied, s.dt_s)[0]
    assert hits >= 100, (hits, ctrl.stats)
    assert active_seen, "no constraint was ever active: the test has no power"
    assert np.linalg.norm(x[:2] - [2.0, 1.0]) < 1.5, x


@pytest.mark.slow
@settings(max_examples=1500, **HYP)
@given(seed=st.integers(0, 2**32 - 1), horizon=st.sampled_from([5, 10, 15, 25]),
       pos_bound=st.booleans(), dup=st.booleans(), repair=st.sampled_from([0, 4, 12]))
def test_hits_equal_quadprog_many(seed, horizon, pos_bound, dup, repair):
    """The slow, large version of the family test (1500 families)."""
    stats = {"hits": 0, "misses": 0, "other_hits": 0, "kinds": set()}
    fam = Family(np.random.default_rng(seed), horizon, pos_bound, dup)
    _exercise_family(fam, n_train=5, n_other=10, stats=stats, repair=repair)


def _soft_reference(H, h, Gam, gam, n_state_rows, rho_l, rho_q):
    """quadprog on the slack QP over [u; s]: min 1/2 u'Hu + h'u + rho_l 1's + rho_q/2 s's,
    Gamma_x u - s <= gamma_x, Gamma_u u <= gamma_u, s >= 0 (independent of soft_qp)."""
    nu, ns = H.shape[0], n_state_rows
    Hs = np.block([[H, np.zeros((nu, ns))], [np.zeros((ns, nu)), rho_q * np.eye(ns)]])
    hs = np.concatenate([h, np.full(ns, rho_l)])
    Gs = np.block([[Gam[:ns], -np.eye(ns)], [Gam[ns:], np.zeros((Gam.shape[0] - ns, ns))],
                   [np.zeros((ns, nu)), -np.eye(ns)]])
    gs = np.concatenate([gam, np.zeros(ns)])
    return qp_reference(Hs, hs, Gs, gs)[:nu]


def test_intermediate_and_recovery_equal_the_soft_qp():
    """Misses and RECOVERY apply the intermediate controller: the slack-softened QP at the
    intermediate horizon (10) over the first 10 stages of the tube; its u equals quadprog on
    an independently built soft QP (tolerance 1e-6: daqp on a QP with 1e3 slack weights)."""
    s = quad_settings()
    checked = {"intermediate": 0, "recovery": 0}
    for v0 in (0.0, 0.5, 1.3, -1.2):
        ctrl = RobustEPC(quad_model(), s)
        x = np.array([0.0, 0.0, 0.0, v0, 0.3 * v0, 0.0])
        ref = np.tile([3.0, -1.0, 0.5, 0.0, 0.0, 0.0], (s.horizon, 1))
        res = ctrl.step(Estimate(x, 1e-5 * np.eye(6)), ref)
        assert res.status in (Status.INTERMEDIATE, Status.RECOVERY), res.status
        (H, h, Gam, gam), _ = _quad_expected(
            dataclasses.replace(s, horizon=10), _truncate(res, 10), x, ref[:10])
        u_ref = _soft_reference(H, h, Gam, gam, 10 * s.state_constraints.rows,
                                s.slack_linear, s.slack_quadratic)
        assert res.u_sequence.shape == (30,)
        np.testing.assert_allclose(res.u_sequence, u_ref, atol=1e-6)
        checked[res.status.value] += 1
    assert checked["intermediate"] >= 1 and checked["recovery"] >= 1, checked


def _truncate(res, ni):
    return dataclasses.replace(res, delta_x=res.delta_x[: ni + 1], delta_u=res.delta_u[:ni])
