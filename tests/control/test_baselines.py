"""Acceptance point 7: the baselines are configurations of the same controller, and they
behave as specified; plus the off-path solve modes."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from repc_companion.control.correction import ModelCorrection
from repc_companion.control.robust_epc import Estimate, RobustEPC, Status
from repc_companion.vehicle import QUADROTOR_0_79KG

from ._ctl import (
    G_M_S2,
    assert_u_close,
    belief_recursion,
    double_integrator_ab,
    independent_condensed,
    qp_reference,
    quad_model,
    quad_settings,
    riccati_gains,
)

LO, HI = QUADROTOR_0_79KG.input_bounds_ned_m_s2()
FIXED_DX = np.array([0.02, 0.02, 0.02, 0.1, 0.12, 0.08])
COV = np.diag([1e-4] * 3 + [4e-4] * 3)


def _fly(mode, steps=60, cov=COV, **kw):
    s = quad_settings(fixed_delta_x=FIXED_DX, **kw).for_mode(mode)
    ctrl = RobustEPC(quad_model(), s)
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    x = np.zeros(6)
    out = []
    for t in range(steps):
        ref = np.tile([3.0, -2.0, -1.0, 0, 0, 0], (s.horizon, 1))
        c = cov if t % 2 == 0 else 2 * cov                     # a time-varying covariance
        res = ctrl.step(Estimate(x, c), ref)
        assert np.all(np.isfinite(res.u_applied))
        assert np.all(res.u_applied >= LO - 1e-9) and np.all(res.u_applied <= HI + 1e-9)
        out.append((x.copy(), c, ref, res))
        x = a @ x + b @ res.u_applied + e
    return s, ctrl, out, x


def test_modes_share_one_controller_class():
    base = quad_settings(fixed_delta_x=FIXED_DX)
    for mode in ("robust-epc", "epc", "rmpc", "fixed-bound", "reactive"):
        s = base.for_mode(mode)
        assert type(RobustEPC(quad_model(), s)) is RobustEPC
        assert (s.q == base.q).all() and (s.state_constraints is base.state_constraints)


def test_epc_has_no_tightening_and_hits_the_nominal_qp():
    s, _ctrl, out, x = _fly("epc")
    assert s.uncertainty == "none" and s.controller == "experience"
    hits = 0
    a, b = double_integrator_ab(s.dt_s, 3)
    u_star = np.array([0, 0, -G_M_S2])
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    for x0, _c, ref, res in out:
        assert res.status in (Status.OK, Status.INTERMEDIATE, Status.RECOVERY)  # BUGS.md #8
        assert not res.delta_x.any() and not res.delta_u.any()
        np.testing.assert_array_equal(res.mu0, x0)
        if res.hit:
            hits += 1
            N = s.horizon
            H, h, G, g = independent_condensed(
                a, b, a @ x0 + b @ u_star + e - x0, s.q, s.r, s.q, N,
                s.state_constraints.G, np.tile(s.state_constraints.g, (N, 1)),
                s.input_constraints.G, np.tile(s.input_constraints.g, (N, 1)), x0, u_star, ref,
                np.zeros(3))
            assert_u_close(res.u_sequence, qp_reference(H, h, G, g), "epc hit")
    assert hits >= 30
    assert np.max(np.abs(x[3:])) <= 1.0 + 1e-6          # the nominal velocity box holds


def test_rmpc_solves_online_every_cycle_at_horizon_10():
    s, ctrl, out, _ = _fly("rmpc", steps=40, tube="paper")  # eq. 3 exactly
    assert s.horizon == 10 and s.online_backend == "osqp"
    a, b = double_integrator_ab(s.dt_s, 3)
    gains = riccati_gains(a, b, s.q, s.r, 10)
    for _x0, c, _ref, res in out:
        assert res.status == Status.ONLINE_QP, res.status
        assert res.delta_x.shape == (11, 6) and res.u_sequence.shape == (30,)
        sig = belief_recursion([a - b @ k for k in gains], c, s.process_noise, s.meas_matrix,
                               s.meas_noise)
        np.testing.assert_allclose(res.delta_x, np.sqrt(ctrl.level * np.diagonal(
            sig, axis1=1, axis2=2)), rtol=1e-8)
        assert not res.hit and res.controller_index == -1
    assert len(ctrl.db) == 0 and ctrl.stats["hits"] == 0


def test_rmpc_solution_is_the_soft_robust_qp():
    """R-MPC's OSQP answer equals quadprog on the independently built slack QP of the robust
    problem (N = 10) to OSQP accuracy (eps 1e-5 -> stated tolerance 1e-3 * max(1, |u|))."""
    from .test_qp_optimality import _quad_expected, _soft_reference

    s, _ctrl, out, _ = _fly("rmpc", steps=40)
    worst = 0.0
    for x0, _c, ref, res in out:
        (H, h, Gam, gam), _ = _quad_expected(s, res, x0, ref)
        u_ref = _soft_reference(H, h, Gam, gam, s.horizon * s.state_constraints.rows,
                                s.slack_linear, s.slack_quadratic)
        err = np.abs(res.u_sequence - u_ref).max() / max(1.0, np.abs(u_ref).max())
        worst = max(worst, err)
    print(f"R-MPC vs quadprog soft QP: worst scaled error {worst:.2e}")
    assert worst <= 1e-3, worst


def test_fixed_bound_uses_the_fixed_delta():
    s, _ctrl, out, _ = _fly("fixed-bound")
    assert s.uncertainty == "fixed"
    hits = 0
    for _x0, _c, _ref, res in out:
        np.testing.assert_array_equal(res.delta_x, np.tile(FIXED_DX, (s.horizon + 1, 1)))
        hits += res.hit
    # delta_u derived from K and the fixed bound: constant too.
    dus = np.array([r.delta_u for *_, r in out])
    np.testing.assert_allclose(dus, np.broadcast_to(dus[0], dus.shape), rtol=1e-12)
    assert np.all(dus > 0) and hits >= 20


def test_robust_epc_bound_follows_the_covariance():
    """Contrast with fixed-bound: Robust EPC's delta_x changes with the covariance."""
    _s, _ctrl, out, _ = _fly("robust-epc", steps=6)
    d = [r.delta_x[0] for *_, r in out]
    np.testing.assert_allclose(d[1], np.sqrt(2) * d[0], rtol=1e-12)


def test_reactive_is_dare_feedback_with_compensation_and_saturation():
    s, ctrl, out, _ = _fly("reactive", steps=40)
    a, b = double_integrator_ab(s.dt_s, 3)
    p = scipy.linalg.solve_discrete_are(a, b, s.q, s.r)
    k_inf = np.linalg.solve(s.r + b.T @ p @ b, b.T @ p @ a)
    u_star = np.array([0, 0, -G_M_S2])
    for x0, _c, ref, res in out:
        assert res.status == Status.REACTIVE and res.u_sequence is None
        exp = np.clip(u_star - k_inf @ (x0 - ref[0]), LO, HI)
        np.testing.assert_allclose(res.u_applied, exp, atol=1e-9)
    assert any(r.saturated for *_, r in out)
    # Disturbance compensation: u_comp is added one to one.
    d = np.array([0.3, -0.2, 0.1])
    corr = ModelCorrection.from_input_disturbance(b, d)
    x0 = np.array([2.9, -2.0, -1.0, 0.0, 0.0, 0.0])
    ref = np.tile([3.0, -2.0, -1.0, 0, 0, 0], (s.horizon, 1))
    r0 = ctrl.step(Estimate(x0, COV), ref)
    r1 = ctrl.step(Estimate(x0, COV), ref, corr)
    np.testing.assert_allclose(r1.u_applied - r0.u_applied, -d, atol=1e-12)


# ---------------------------------------------------------------- solve modes
@pytest.mark.parametrize("mode,delay", [("inline", 0), ("delayed", 3)])
def test_solve_modes_learn_on_the_quadrotor(mode, delay):
    _s, ctrl, _out, _ = _fly("robust-epc", steps=60, solve_mode=mode, solve_delay_steps=delay)
    assert ctrl.stats["added"] >= 1 and ctrl.stats["hits"] >= 20, ctrl.stats


def test_worker_mode_never_solves_on_the_control_path():
    s = quad_settings(solve_mode="worker")
    ctrl = RobustEPC(quad_model(), s)
    ref = np.tile([3.0, 0, 0, 0, 0, 0], (25, 1))
    res = ctrl.step(Estimate(np.zeros(6), COV), ref)
    assert res.status == Status.INTERMEDIATE and len(ctrl.db) == 0
    reqs = ctrl.take_requests()
    assert len(reqs) == 1
    solver = ctrl.make_solver()
    eid = ctrl.merge(solver.solve(reqs[0]))
    assert eid >= 0 and len(ctrl.db) == 1
    assert ctrl.step(Estimate(np.zeros(6), COV), ref).hit


def test_delayed_solves_are_usable_for_a_relinearized_model():
    """Skid-steer (relinearized every cycle, so the model version changes every cycle) with
    the solve one cycle off the control path: the database must still learn."""
    from .test_qp_optimality import _skid_settings

    model, s = _skid_settings(solve_mode="delayed", solve_delay_steps=1)
    ctrl = RobustEPC(model, s)
    from repc_companion.control.discretize import rk4_with_jacobians
    x = np.zeros(5)
    for _ in range(60):
        res = ctrl.step(Estimate(x, 1e-6 * np.eye(5)), np.tile([2.0, 1.0, 0, 0, 0], (10, 1)))
        x = rk4_with_jacobians(model, x, res.u_applied, s.dt_s)[0]
    assert len(ctrl.db) >= 1 and ctrl.stats["hits"] >= 1, ctrl.stats


def test_epc_noise_free_flight_has_no_spurious_recovery():
    """Noise-free EPC flight along the velocity limit: the plan keeps v exactly at vmax, so
    the state is on the bound up to rounding; one ulp beyond it must not count as 'outside
    the nominal set' (RECOVERY and the intermediate controller instead of the database)."""
    _s, _ctrl, out, _ = _fly("epc", steps=200)
    rec = [(t, x0[3] - 1.0) for t, (x0, _c, _r, res) in enumerate(out)
           if res.status == Status.RECOVERY]
    assert not rec, f"{len(rec)} RECOVERY steps of 200, excess velocity {rec[:3]}"
