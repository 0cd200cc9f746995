"""Acceptance point 6: bad inputs give statuses (never exceptions or NaN), bad settings fail
at construction with a ValueError naming the setting and the value."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from repc_companion.control.constraints import Polytope
from repc_companion.control.correction import ModelCorrection
from repc_companion.control.robust_epc import GOOD, Estimate, RobustEPC, Status
from repc_companion.control.settings import EPCSettings
from repc_companion.vehicle import QUADROTOR_0_79KG

from ._ctl import quad_model, quad_settings

LO, HI = QUADROTOR_0_79KG.input_bounds_ned_m_s2()
REF = np.tile([1.0, 0.0, -1.0, 0.0, 0.0, 0.0], (25, 1))
X0 = np.array([0.0, 0.0, 0.0, 0.2, -0.1, 0.0])
COV = np.diag([1e-4] * 3 + [4e-4] * 3)

_CTRL = {}


def _ctrl(**kw):
    key = tuple(sorted(kw.items()))
    if key not in _CTRL:
        _CTRL[key] = RobustEPC(quad_model(), quad_settings(**kw))
    return _CTRL[key]


def _assert_sane(res, n=6, m=3, N=25):
    assert res.u_applied.shape == (m,) and np.all(np.isfinite(res.u_applied)), res
    assert np.all(res.u_applied >= LO - 1e-9) and np.all(res.u_applied <= HI + 1e-9), res
    assert res.mu0.shape == (n,) and res.delta_x.shape == (N + 1, n)
    assert res.delta_u.shape == (N, m)
    assert isinstance(res.status, Status)


@pytest.mark.parametrize("x", [
    np.array([np.nan, 0, 0, 0, 0, 0]), np.array([0, 0, 0, np.inf, 0, 0]),
    np.array([0, 0, -np.inf, 0, 0, 0]), np.zeros(5), np.zeros((2, 3)).reshape(-1)[:4], None,
])
def test_bad_estimate(x):
    res = _ctrl().step(Estimate(x, COV), REF)
    assert res.status == Status.BAD_ESTIMATE and res.reason
    _assert_sane(res)
    np.testing.assert_allclose(res.u_applied, quad_model().nominal_input(np.zeros(6)))


def _asym():
    c = COV.copy()
    c[0, 3] = 1e-3
    return c


def _not_psd():
    c = COV.copy()
    c[3, 4] = c[4, 3] = 1e-2          # |rho| = 25 > 1
    return c


@pytest.mark.parametrize("cov,why", [
    (np.full((6, 6), np.nan), "NaN"), (np.where(np.eye(6) > 0, np.inf, 0.0), "NaN/Inf"),
    (_asym(), "symmetric"), (_not_psd(), "semidefinite"), (-COV, "negative"),
    (np.eye(5), "shape"),
])
def test_bad_covariance_uses_the_fallback(cov, why):
    ctrl = _ctrl()
    res = ctrl.step(Estimate(X0, cov), REF)
    assert res.status == Status.BAD_COVARIANCE and why in res.reason, res.reason
    _assert_sane(res)
    assert res.u_sequence is not None          # a real controller ran on the fallback bound
    # The fallback bound is the documented one: 0.1 per state (no fallback_cov configured).
    np.testing.assert_allclose(res.delta_x[0], np.full(6, 0.1), rtol=1e-12)


def test_bad_covariance_with_configured_fallback():
    fb = np.diag([1e-3] * 3 + [2e-3] * 3)
    ctrl = RobustEPC(quad_model(), quad_settings(fallback_cov=fb))
    res = ctrl.step(Estimate(X0, np.full((6, 6), np.nan)), REF)
    assert res.status == Status.BAD_COVARIANCE
    np.testing.assert_allclose(res.delta_x[0], np.sqrt(ctrl.level * np.diag(fb)), rtol=1e-12)
    _assert_sane(res)


def test_bad_measurement_covariance():
    res = _ctrl().step(Estimate(X0, COV, meas_cov=np.full((6, 6), np.nan)), REF)
    assert res.status == Status.BAD_COVARIANCE
    _assert_sane(res)


@pytest.mark.parametrize("ref", [
    np.full((25, 6), np.nan), np.where(np.arange(150).reshape(25, 6) == 7, np.inf, 0.0),
    np.zeros((25, 5)), np.zeros((0, 6)), "abc", None,
])
def test_bad_reference_holds_position(ref):
    res = _ctrl().step(Estimate(X0, COV), ref)
    assert res.status == Status.BAD_REFERENCE
    _assert_sane(res)
    assert res.u_sequence is not None


@pytest.mark.parametrize("corr", [
    ModelCorrection(np.full(6, np.nan), np.zeros(3)),
    ModelCorrection(np.zeros(6), np.array([0.0, np.inf, 0.0])),
    ModelCorrection(np.zeros(5), np.zeros(3)),
])
def test_bad_correction_is_ignored(corr):
    ctrl = _ctrl()
    good = ctrl.step(Estimate(X0, COV), REF, None)
    res = ctrl.step(Estimate(X0, COV), REF, corr)
    assert res.status == Status.BAD_CORRECTION
    _assert_sane(res)
    np.testing.assert_allclose(res.u_applied, good.u_applied, atol=1e-7)


def test_tightened_state_set_empty():
    """Velocity variance so large that delta_0 > vmax: the tightened box is empty."""
    res = _ctrl().step(Estimate(np.zeros(6), np.diag([1e-6] * 3 + [0.2] * 3)), REF)
    assert res.status == Status.TIGHTENED_EMPTY and res.reason
    _assert_sane(res)
    assert res.u_sequence is not None


@pytest.mark.parametrize("scale", [1e2, 1e6])
def test_tightened_set_empty_with_huge_covariance(scale):
    """A huge covariance empties the tightened state *and input* sets: the status must say so
    (TIGHTENED_EMPTY) and the soft intermediate controller must still produce a command."""
    res = _ctrl().step(Estimate(np.zeros(6), scale * np.eye(6)), REF)
    _assert_sane(res)
    assert res.status == Status.TIGHTENED_EMPTY, (res.status, res.reason)


@pytest.mark.parametrize("tightening", ["box", "marginal"])
def test_belief_recursion_without_finite_answer_flies_the_fallback_tube(tightening):
    """Zero W, P and V: C P C^T + V is singular and the recursion has no finite bound. An
    infinite bound must not become NaN limits (inf * 0), which a solver reads as no limit
    (the plan then left the 1 m/s box: 1.83 m/s): the fallback covariance's tube is flown,
    reported as bad_covariance, and nothing warns."""
    ctrl = RobustEPC(quad_model(), quad_settings(process_noise=0.0, tightening=tightening))
    far = np.zeros((25, 6))
    far[:, 0] = 100.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = ctrl.step(Estimate(np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6))), far)
    _assert_sane(res)
    assert res.status is Status.BAD_COVARIANCE and "no finite bound" in res.reason
    assert np.isfinite(res.delta_x).all() and res.delta_x[1:, 3].min() > 0
    h, gamma = ctrl.last_qp
    assert np.isfinite(h).all() and np.isfinite(gamma).all()
    # the intermediate plan's predicted north velocity (from rest at hover: Bc u) stays
    # inside the tightened box
    v_n = (ctrl._prob_i.Bc @ res.u_sequence).reshape(-1, 6)[:, 3]
    assert v_n.max() <= 1.0 - res.delta_x[1:, 3].min() + 1e-6, v_n.max()


def test_no_measured_rows_with_an_empty_v():
    """p = 0 and the matching (0, 0) V, numpy and compiled paths: no V to weigh, no error."""
    s = _base(meas_matrix=np.zeros((0, 6)))
    ctrl = RobustEPC(quad_model(), dataclasses.replace(s, process_noise=1e-6))
    for _ in range(5):
        res = ctrl.step(Estimate(X0, COV, np.zeros((0, 0))), REF)
        assert res.status in GOOD, res


garbage_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300, np.nan, np.inf, -np.inf, 1e6, -1e6]))


def _arr(shape):
    return st.lists(garbage_floats, min_size=int(np.prod(shape)),
                    max_size=int(np.prod(shape))).map(lambda v: np.array(v).reshape(shape))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@settings(max_examples=150, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(x=st.one_of(_arr((6,)), st.just(X0)), cov=st.one_of(_arr((6, 6)), st.just(COV)),
       ref=st.one_of(_arr((25, 6)), _arr((3, 6)), _arr((6,)), st.just(REF)),
       corr=st.one_of(st.none(), st.tuples(_arr((6,)), _arr((3,))).map(
           lambda t: ModelCorrection(*t))),
       meas=st.one_of(st.none(), _arr((6, 6))))
def test_garbage_never_raises_nor_returns_nan(x, cov, ref, corr, meas):
    ctrl = _ctrl()
    res = ctrl.step(Estimate(x, cov, meas), ref, corr)
    _assert_sane(res)
    _check_garbage_result(ctrl, res, x)


def _check_garbage_result(ctrl, res, x):
    if not np.all(np.isfinite(x)):
        assert res.status == Status.BAD_ESTIMATE
    # The controller is still usable afterwards.
    res2 = ctrl.step(Estimate(X0, COV), REF)
    assert res2.status in GOOD
    _assert_sane(res2, N=ctrl.s.horizon)


# ---------------------------------------------------------------- settings validation
def _base(**kw):
    g_in, lim_in = QUADROTOR_0_79KG.input_constraint_rows()
    sc = Polytope.box(6, {3: (-1, 1), 4: (-1, 1), 5: (-1, 1)})
    args = dict(n=6, m=3, state_constraints=sc, input_constraints=Polytope(g_in, lim_in))
    args.update(kw)
    return EPCSettings(**args)


@pytest.mark.parametrize("field,value", [
    ("horizon", 0), ("horizon", 2.5), ("horizon", -3), ("capacity", 0), ("n", 0),
    ("intermediate_horizon", 0), ("max_pending", 0), ("max_primal_checks", 0),
    ("dt_s", 0.0), ("dt_s", -0.01), ("dt_s", float("nan")), ("dt_s", float("inf")),
    ("alpha", 0.0), ("alpha", 0.5), ("alpha", 1.2), ("alpha", float("nan")),
    ("terminal", "lqr"), ("tightening", "ellipsoid"), ("uncertainty", "gaussian"),
    ("controller", "mpc"), ("solve_mode", "async"), ("solver_backend", "proxsuite"),
    ("online_backend", "quadprog"), ("solve_delay_steps", -1), ("eps_primal", -1e-9),
    ("eps_dual", float("nan")), ("active_tol", -1.0), ("slack_linear", float("inf")),
    ("slack_quadratic", 0.0), ("q", -1.0), ("q", [1.0] * 5), ("q", float("nan")),
    ("r", 0.0), ("r", [[1.0, 2.0, 0], [0, 1.0, 0], [0, 0, 1.0]]), ("process_noise", -1e-6),
    ("meas_noise", 0.0), ("meas_noise", float("nan")), ("meas_matrix", np.full((3, 6), np.nan)),
    ("meas_matrix", np.eye(5)), ("fallback_cov", -1.0),
])
def test_bad_settings_name_the_field_and_value(field, value):
    with pytest.raises(ValueError) as exc:
        _base(**{field: value})
    msg = str(exc.value)
    assert msg.startswith(field) or f"{field}:" in msg, msg
    if isinstance(value, (int, float, str)) and not isinstance(value, bool):
        assert repr(value) in msg or str(value) in msg, msg


@pytest.mark.parametrize("kw,field", [
    (dict(uncertainty="fixed"), "fixed_delta_x"),
    (dict(uncertainty="fixed", fixed_delta_x=-0.1), "fixed_delta_x"),
    (dict(uncertainty="fixed", fixed_delta_x=0.1, fixed_delta_u=np.nan), "fixed_delta_u"),
    (dict(state_constraints=Polytope.box(5, {0: (-1, 1)})), "state_constraints"),
    (dict(input_constraints=Polytope.box(2, {0: (-1, 1)})), "input_constraints"),
])
def test_bad_dependent_settings(kw, field):
    with pytest.raises(ValueError, match=field):
        _base(**kw)


def test_for_mode_rejects_unknown_mode():
    with pytest.raises(ValueError, match="'mpc'"):
        _base().for_mode("mpc")


def test_fixed_delta_wrong_length_names_the_setting():
    with pytest.raises(ValueError, match="fixed_delta_x"):
        _base(uncertainty="fixed", fixed_delta_x=[0.1] * 7)


def test_model_settings_dimension_mismatch():
    g_in, lim_in = QUADROTOR_0_79KG.input_constraint_rows()
    s = EPCSettings(5, 3, Polytope.box(5, {0: (-1, 1)}), Polytope(g_in, lim_in))
    with pytest.raises(ValueError, match="n=5"):
        RobustEPC(quad_model(), s)


def test_settings_without_measurement_rows():
    """p = 0 measurement rows (no measurement update in the tube) is supported by the tube
    code (``propagate_belief``: ``c.shape[0] > 0``) and by ``__post_init__``'s own
    ``if c.shape[0] and ...`` guard, but the construction fails inside numpy."""
    s = _base(meas_matrix=np.zeros((0, 6)))
    assert s.meas_matrix.shape == (0, 6) and s.meas_noise.shape == (0, 0)
    ctrl = RobustEPC(quad_model(), dataclasses.replace(s, process_noise=1e-6))
    res = ctrl.step(Estimate(X0, COV), REF)
    assert res.status in GOOD


_MODES = {}


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("mode", ["epc", "rmpc", "fixed-bound", "reactive"])
@settings(max_examples=40, derandomize=True, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture])
@given(x=st.one_of(_arr((6,)), st.just(X0)), cov=st.one_of(_arr((6, 6)), st.just(COV)),
       ref=st.one_of(_arr((25, 6)), _arr((6,)), st.just(REF)),
       corr=st.one_of(st.none(), st.tuples(_arr((6,)), _arr((3,))).map(
           lambda t: ModelCorrection(*t))))
def test_garbage_every_mode(mode, x, cov, ref, corr):
    if mode not in _MODES:
        kw = dict(fixed_delta_x=0.05) if mode == "fixed-bound" else {}   # BUGS.md #11
        s = quad_settings(**kw).for_mode(mode)
        _MODES[mode] = RobustEPC(quad_model(), s)
    ctrl = _MODES[mode]
    res = ctrl.step(Estimate(x, cov), ref, corr)
    _assert_sane(res, N=ctrl.s.horizon)
    _check_garbage_result(ctrl, res, x)


@pytest.mark.parametrize("mode", ["robust-epc", "epc", "rmpc"])
@pytest.mark.parametrize("fixed", [0.05, [0.05] * 6])
def test_bad_covariance_with_fixed_delta_configured_for_another_mode(mode, fixed):
    """One settings object for all baselines (for_mode) carries fixed_delta_x for the
    fixed-bound comparison; in the other modes a bad covariance must still give
    BAD_COVARIANCE, not an exception."""
    ctrl = RobustEPC(quad_model(), quad_settings(fixed_delta_x=fixed).for_mode(mode))
    res = ctrl.step(Estimate(X0, np.full((6, 6), np.nan)), REF)
    assert res.status == Status.BAD_COVARIANCE
    _assert_sane(res, N=ctrl.s.horizon)


@pytest.mark.parametrize("garbage", ["reference", "state"])
def test_rmpc_recovers_after_one_garbage_cycle(garbage):
    """R-MPC (OSQP, warm-started): one cycle with a 1e20 reference or state must not break
    the following well-posed cycles."""
    ctrl = RobustEPC(quad_model(), quad_settings().for_mode("rmpc"))
    assert ctrl.step(Estimate(X0, COV), REF).status == Status.ONLINE_QP
    if garbage == "reference":
        ctrl.step(Estimate(X0, COV), np.full((25, 6), 1e20))
    else:
        ctrl.step(Estimate(np.full(6, 1e20), COV), REF)
    after = [ctrl.step(Estimate(X0, COV), REF).status for _ in range(5)]
    assert after[-1] == Status.ONLINE_QP, after


@pytest.mark.parametrize("scale", [1.0, 1e2])
def test_tightened_input_set_empty_with_non_box_input_rows(scale):
    """The exact tilt limit (box + inscribed tilt cone rows, a non-box input polytope): a
    covariance that empties the tightened input set is TIGHTENED_EMPTY with a soft command,
    as for the plain box (test_tightened_set_empty_with_huge_covariance)."""
    box_g, box_l = QUADROTOR_0_79KG.input_constraint_rows()
    cone_g, cone_l = QUADROTOR_0_79KG.tilt_cone_rows(8)
    s = dataclasses.replace(quad_settings(), input_constraints=Polytope(
        np.vstack([box_g, cone_g]), np.concatenate([box_l, cone_l])))
    res = RobustEPC(quad_model(), s).step(Estimate(np.zeros(6), scale * np.eye(6)), REF)
    _assert_sane(res)
    assert res.status == Status.TIGHTENED_EMPTY, (res.status, res.reason)
