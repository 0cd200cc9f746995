"""The compiled hit path (``control/hit_path.py``, ``_tube_kernel.hit_path``) == the numpy step.

Two controllers with the daemon's configuration (lag model, N = 25, belief propagation, box
tightening, anchored/monotone/paper tubes) see the same seeded closed loop: one runs the
compiled path, the other only the numpy step. Every cycle must agree (status, hit, entry,
command, mu_0, tube, input sequence), the compiled path must have served most cycles, and the
loop must include projected starts (eq. 19's clip). The cases the kernel hands back (invalid
covariance, NaN state, a state outside the nominal set, ...) are checked one by one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from repc_companion.config import build_settings
from repc_companion.control import kernels
from repc_companion.control.hit_path import HitPath
from repc_companion.control.robust_epc import Estimate, RobustEPC, Status
from repc_companion.demo.run import demo_config

pytestmark = pytest.mark.skipif(kernels.compiled is None, reason=kernels.UNAVAILABLE_REASON)


@pytest.fixture(autouse=True)
def _kernel_env(monkeypatch):
    monkeypatch.delenv(kernels.ENV_VAR, raising=False)


def _settings(tmp_path, tube: str):
    cfg = demo_config("linear_noise", "robust-epc", 5000, 5001, tmp_path, True, "px4",
                      {"controller": {"tube": tube}})
    return build_settings(cfg)


def _ctrl_settings(settings):
    """The daemon's controller settings with new controllers solved inline (no worker)."""
    return dataclasses.replace(settings.controller, solve_mode="inline")


def _pair(settings):
    fast = RobustEPC(settings.model, _ctrl_settings(settings))
    ref = RobustEPC(settings.model, _ctrl_settings(settings))
    ref.use_hit_path = False
    return fast, ref


def _assert_same(a, b):
    assert a.status == b.status and a.hit == b.hit and a.derived == b.derived
    assert a.controller_index == b.controller_index
    assert a.saturated == b.saturated
    np.testing.assert_allclose(a.u_applied, b.u_applied, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.mu0, b.mu0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.delta_x, b.delta_x, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a.delta_u, b.delta_u, rtol=1e-12, atol=1e-15)
    if b.u_sequence is not None:
        np.testing.assert_allclose(a.u_sequence, b.u_sequence, rtol=0, atol=1e-9)


class _Loop:
    """A seeded closed loop along a line at 95 % of the velocity limit, with a noisy state,
    a time-varying covariance and two measurement-noise levels."""

    def __init__(self, settings, seed: int):
        self.rng = np.random.default_rng(seed)
        self.ctrl = RobustEPC(settings.model, _ctrl_settings(settings))
        n = self.ctrl.model.n
        self.vmax = float(settings.controller.state_constraints.g[0])
        self.x = np.zeros(n)
        self.x[2], self.x[8] = -1.0, -9.80665
        self.V = (np.diag([1e-4] * 3 + [4e-4] * 3), np.diag([4e-4] * 3 + [2.5e-3] * 3))

    def sample(self, k: int):
        """(Estimate, reference (N, n)) of cycle ``k``."""
        x = self.x
        return Estimate(x.copy(), self.cov(k), self.V[(k // 150) % 2]), self.reference(k, x)

    def cov(self, k: int):
        n, t = self.ctrl.model.n, k * self.ctrl.s.dt_s
        s_pos, s_vel = 0.01 + 0.01 * abs(np.sin(0.7 * t)), 0.02 + 0.03 * abs(np.sin(0.3 * t))
        return np.diag([s_pos ** 2] * 3 + [s_vel ** 2] * 3 + [0.09] * (n - 6))

    def reference(self, k: int, x):
        ctrl = self.ctrl
        n, N, dt = ctrl.model.n, ctrl.s.horizon, ctrl.s.dt_s
        t = k * dt
        speed = 0.95 * self.vmax * min(1.0, t / 1.0) * (1 if (t // 3.0) % 2 == 0 else -1)
        ref = np.zeros((N, n))
        ref[:, 1] = x[1] + speed * dt * np.arange(1, N + 1)
        ref[:, 2] = -1.0
        ref[:, 4] = speed
        ref[:, 8] = -9.80665
        return ref

    def advance(self, u):
        self.x = self.ctrl.disc.predict(self.x, u)
        self.x[:6] += self.rng.normal(0.0, [0.002] * 3 + [0.01] * 3)


def _feedforward(ctrl, r):
    """(N, m) input reference of a reference r (N, n): the model's thrust along its velocity
    (the first stage's velocity repeated as v_0)."""
    vel = np.vstack([r[:1, 3:6], r[:, 3:6]])
    vel[:, 0] += 0.3 * np.sin(np.arange(vel.shape[0]) * 0.2)     # a curved reference
    return ctrl.model.reference_thrust(vel, ctrl.s.dt_s)


@pytest.mark.parametrize("tube,seed,ff", [("anchored", 0, False), ("anchored", 1, True),
                                          ("monotone", 2, True), ("paper", 3, False)])
def test_compiled_hit_path_equals_the_numpy_step_in_a_closed_loop(tmp_path, tube, seed, ff):
    settings = _settings(tmp_path, tube)
    fast, ref = _pair(settings)
    assert "no model version" in HitPath.why_not(fast)
    served = projected = saturated = 0
    sim = _Loop(settings, seed)
    for k in range(900):
        est, r = sim.sample(k)
        u_ff = _feedforward(fast, r) if ff else None
        a = fast.step(est, r, None, u_ff)
        b = ref.step(est, r, None, u_ff)
        _assert_same(a, b)
        served += "hit_path_us" in a.timings_us
        projected += a.hit and bool(np.any(a.mu0 != est.x))
        saturated += a.saturated
        sim.advance(b.u_applied)
        fast.prepare_next()
    assert len(fast.db) == len(ref.db) and fast.stats["hits"] == ref.stats["hits"]
    assert served >= 0.6 * 900, served
    assert projected > 0            # eq. 19's clip ran in the kernel, not only x0 = mu0
    assert fast._hit_path is not None


def test_look_ahead_finds_the_next_controller_off_the_latency_path(tmp_path):
    """``prepare_next`` with the predicted next cycle: more cycles are served by the compiled
    path (the controller the database would find by a scan or derive is tried first), and
    every command of a cycle both controllers answer from the database is the same optimum."""
    settings = _settings(tmp_path, "anchored")
    look, ref = _pair(settings)
    plain, _ = _pair(settings)
    sim = _Loop(settings, 0)
    both = 0
    for k in range(900):
        est, r = sim.sample(k)
        a, b, c = look.step(est, r), ref.step(est, r), plain.step(est, r)
        if a.hit and b.hit:
            both += 1
            np.testing.assert_allclose(a.u_applied, b.u_applied, rtol=0, atol=1e-9)
        _assert_same(c, b)
        x_pred = look.predict(est.x, a.u_applied)
        look.prepare_next(Estimate(x_pred, sim.cov(k + 1), sim.V[((k + 1) // 150) % 2]),
                          sim.reference(k + 1, x_pred))
        plain.prepare_next()
        sim.advance(b.u_applied)
    assert both >= 0.9 * 900
    assert look.stats["compiled_hits"] > plain.stats["compiled_hits"]
    assert look.stats["hits"] >= ref.stats["hits"]


def test_the_reference_part_of_the_qp_is_reused_only_for_the_same_reference(tmp_path):
    """The kernel's ext cache (h_ext, z_ext of the reference and input reference): cycles
    with the reference of the cycle before reuse it, a reference or input reference that
    differs in one element redoes it; the commands equal the numpy step's either way."""
    settings = _settings(tmp_path, "anchored")
    fast, ref = _pair(settings)
    sim = _Loop(settings, 4)
    N, n = fast.s.horizon, fast.model.n
    reused = redone = 0
    r = u_ff = None
    for k in range(600):
        est, r_k = sim.sample(k)
        if r is None or k % 5 == 0:                 # a new reference every fifth cycle
            r, u_ff = r_k, _feedforward(fast, r_k)
        elif k % 5 == 3:                            # one element of the input reference
            u_ff = u_ff.copy()
            u_ff[7, 0] += 1e-3
        hp = fast._hit_path
        cached = None if hp is None or hp.ext[0] != 1.0 else hp.ext[1:1 + N * n].copy()
        a, b = fast.step(est, r, None, u_ff), ref.step(est, r, None, u_ff)
        _assert_same(a, b)
        if "hit_path_us" in a.timings_us and cached is not None:
            same = np.array_equal(cached, r.reshape(-1))
            reused += same
            redone += not same
            np.testing.assert_array_equal(fast._hit_path.ext[1:1 + N * n], r.reshape(-1))
        sim.advance(b.u_applied)
        fast.prepare_next()
    assert reused >= 300 and redone >= 60, (reused, redone)


def _warm(tmp_path):
    settings = _settings(tmp_path, "anchored")
    fast, ref = _pair(settings)
    sim = _Loop(settings, 7)
    for k in range(120):
        est, r = sim.sample(k)
        fast.step(est, r)
        sim.advance(ref.step(est, r).u_applied)
    return fast, ref, est, r


@pytest.mark.parametrize("case", ["nan_state", "bad_cov", "outside", "nan_reference",
                                  "short_reference", "bad_meas_cov", "nan_correction",
                                  "nan_input_reference", "short_input_reference",
                                  # arrays of another shape, layout or type (kernel code -8)
                                  "row_state", "list_state", "fortran_cov", "flat_cov",
                                  "float32_reference", "transposed_reference",
                                  "column_correction", "transposed_input_reference"])
def test_cases_the_kernel_hands_back_run_the_numpy_step(tmp_path, case):
    fast, ref, est, r = _warm(tmp_path)
    x, cov, V = est.x.copy(), est.cov.copy(), est.meas_cov
    corr = u_ff = None
    if case == "nan_state":
        x[3] = np.nan
    elif case == "bad_cov":
        cov[0, 1] = 1.0                         # not symmetric
    elif case == "outside":
        x[4] = 10.0                             # far beyond the velocity limit
    elif case == "nan_reference":
        r = r.copy()
        r[3, 1] = np.nan
    elif case == "short_reference":
        r = r[:5]
    elif case == "bad_meas_cov":
        V = -np.eye(6)
    elif case == "nan_input_reference":
        u_ff = _feedforward(fast, r)
        u_ff[2, 1] = np.nan
    elif case == "short_input_reference":
        u_ff = _feedforward(fast, r)[:4]
    elif case == "row_state":
        x = x[None, :]
    elif case == "list_state":
        x = x.tolist()
    elif case == "fortran_cov":
        cov = np.asfortranarray(cov + 1e-6 * np.ones_like(cov))   # symmetric, F-ordered
    elif case == "flat_cov":
        cov = cov.reshape(-1)
    elif case == "float32_reference":
        r = r.astype(np.float32)
    elif case == "transposed_reference":
        r = np.ascontiguousarray(r.T)
    elif case == "transposed_input_reference":
        u_ff = np.ascontiguousarray(_feedforward(fast, r).T)
    elif case == "column_correction":
        from repc_companion.control.correction import ModelCorrection
        corr = ModelCorrection(np.zeros((x.shape[0], 1)), np.zeros(3))
    else:
        from repc_companion.control.correction import ModelCorrection
        corr = ModelCorrection(np.full(x.shape, np.nan), np.zeros(3))
    e = Estimate(x, cov, V)
    a, b = fast.step(e, r, corr, u_ff), ref.step(e, r, corr, u_ff)
    assert "hit_path_us" not in a.timings_us
    _assert_same(a, b)
    if case == "nan_state":
        assert a.status == Status.BAD_ESTIMATE
    if case.endswith("input_reference"):
        assert a.status == Status.BAD_REFERENCE and "input reference" in a.reason


def test_why_not_names_the_configurations_it_does_not_cover(tmp_path):
    cfg = demo_config("linear_noise", "epc", 5000, 5001, tmp_path, True, "px4", {})
    s = build_settings(cfg)
    ctrl = RobustEPC(s.model, s.controller)
    assert "experience/none/box" in HitPath.why_not(ctrl)
    fast, _ref, _e, _r = _warm(tmp_path)
    assert HitPath.why_not(fast) is None


def test_feedforward_off_ignores_the_input_reference(tmp_path):
    """settings.feedforward False: the paper's cost (u* + u_c at every stage) whatever input
    reference is passed, on the compiled and the numpy path alike."""
    settings = _settings(tmp_path, "anchored")
    ctrl_s = dataclasses.replace(_ctrl_settings(settings), feedforward=False)
    off = [RobustEPC(settings.model, ctrl_s) for _ in range(2)]
    off[1].use_hit_path = False
    plain, _ = _pair(settings)
    sim = _Loop(settings, 5)
    for k in range(200):
        est, r = sim.sample(k)
        u_ff = _feedforward(plain, r)
        a, b, c = off[0].step(est, r, None, u_ff), off[1].step(est, r, None, u_ff), \
            plain.step(est, r)
        _assert_same(a, c)
        _assert_same(b, c)
        sim.advance(c.u_applied)


def test_warm_up_builds_the_caches_and_leaves_the_controller_as_it_was(tmp_path):
    """RobustEPC.warm_up (the daemon calls it before flying): the model caches, the compiled
    hit path and the database's factors exist afterwards; the database, the statistics, the
    step count and the pending solves are unchanged; the warm-up cycle's solve request comes
    back (to warm a worker's solver)."""
    fast, _ref, est, _r = _warm(tmp_path)
    fresh = RobustEPC(fast.model, dataclasses.replace(fast.s, solve_mode="worker"))
    fresh.db.load_dict(fast.db.to_dict())
    before = (fresh.db.to_dict(), dict(fresh.stats), fresh.step_count, fresh.db.changes)
    reqs = fresh.warm_up(est.x, est.cov, est.meas_cov)
    assert (fresh.db.to_dict(), dict(fresh.stats), fresh.step_count, fresh.db.changes) == before
    assert fresh.take_requests() == []
    assert len(reqs) == 1                         # the scratch database missed
    assert fresh._ver is not None and fresh._hit_path is not None
    assert all(b.dirty is False for b in fresh.db._buckets.values())
    assert set(fresh.db._fac) == set(e.id for e in fresh.db.entries())
