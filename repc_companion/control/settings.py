"""Controller settings (frozen, validated at construction) and the baseline presets.

Every bad value raises ``ValueError`` naming the setting and the value. The YAML layer
(``repc_companion.config``) maps onto these dataclasses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from repc_companion.control.constraints import Polytope

CONTROLLERS = ("experience", "online-qp", "reactive")
UNCERTAINTY = ("belief", "fixed", "none")
TIGHTENING = ("box", "marginal")
SOLVE_MODES = ("worker", "inline", "delayed")
TERMINAL = ("stage", "dare")
TUBES = ("monotone", "anchored", "paper")
MODES = ("robust-epc", "epc", "rmpc", "fixed-bound", "reactive")


def _as_matrix(name: str, value, dim: int) -> np.ndarray:
    """A weight/covariance given as a scalar, a diagonal (dim,) or a matrix (dim, dim)."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(dim, float(a))
    if a.ndim == 1:
        if a.shape[0] != dim:
            raise ValueError(f"{name}: expected {dim} diagonal values, got {a.shape[0]}")
        a = np.diag(a)
    if a.shape != (dim, dim):
        raise ValueError(f"{name}: expected shape ({dim}, {dim}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: values must be finite, got {value!r}")
    if a.size and np.max(np.abs(a - a.T)) > 1e-12 * max(1.0, np.max(np.abs(a))):
        raise ValueError(f"{name}: matrix must be symmetric")
    return a


def _broadcast(name: str, value, dim: int) -> np.ndarray:
    try:
        return np.broadcast_to(np.asarray(value, dtype=float), (dim,)).copy()
    except (ValueError, TypeError):
        raise ValueError(f"{name}: must be a scalar or {dim} values, got {value!r}") from None


@dataclass(frozen=True)
class EPCSettings:
    """Robust EPC and its baselines (DESIGN.md section 2).

    Shapes: n states, m inputs, p measured outputs. Matrices may be given as a scalar, a
    diagonal or a full matrix; after construction they are full float arrays.
    """

    n: int
    m: int
    state_constraints: Polytope
    input_constraints: Polytope
    q: object = 1.0
    r: object = 1.0
    horizon: int = 25
    dt_s: float = 0.01
    terminal: str = "stage"
    alpha: float = 0.001
    tightening: str = "box"
    tube: str = "anchored"                 # stage-1 bound >= stage 0 | "monotone" | "paper"
    uncertainty: str = "belief"
    controller: str = "experience"
    fixed_delta_x: object = None           # (n,) state bound for uncertainty="fixed"
    fixed_delta_u: object = None           # (m,) input bound; None: derived from K and delta_x
    process_noise: object = 0.0            # W (n, n) per period
    meas_matrix: object = None             # C (p, n); None: identity (full state measured)
    meas_noise: object = 1e-4              # V (p, p) default when the estimate carries none
    fallback_cov: object = None            # Sigma used when the estimate's is invalid
    capacity: int = 300
    eps_primal: float = 1e-8
    eps_dual: float = 1e-9
    max_primal_checks: int = 64
    repair_iterations: int = 4             # active-set steps from the last hit before a miss
    intermediate_horizon: int = 10
    slack_linear: float = 1e3
    slack_quadratic: float = 1e2
    solver_backend: str = "daqp"           # new-controller solves
    online_backend: str = "daqp"           # R-MPC and the intermediate controller
    solve_mode: str = "inline"
    solve_delay_steps: int = 0
    max_pending: int = 1
    active_tol: float = 1e-9
    # Honour a per-stage input reference passed to step() (a feed-forward of the reference's
    # acceleration); False: u* + u_c at every stage whatever is passed (the paper's cost).
    feedforward: bool = True
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        def bad(name, value, why):
            raise ValueError(f"{name}: {why}, got {value!r}")

        for name in ("n", "m", "horizon", "capacity", "intermediate_horizon", "max_pending",
                     "max_primal_checks"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                bad(name, v, "must be a positive integer")
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            bad("dt_s", self.dt_s, "must be a positive number")
        if not (0.0 < self.alpha < 0.5):
            bad("alpha", self.alpha, "must be in (0, 0.5)")
        for name, allowed in (("terminal", TERMINAL), ("tightening", TIGHTENING),
                              ("uncertainty", UNCERTAINTY), ("controller", CONTROLLERS),
                              ("solve_mode", SOLVE_MODES)):
            v = getattr(self, name)
            if v not in allowed:
                bad(name, v, f"must be one of {', '.join(allowed)}")
        for name in ("solver_backend", "online_backend"):
            v = getattr(self, name)
            if v not in ("daqp", "osqp"):
                bad(name, v, "must be daqp or osqp")
        if not isinstance(self.repair_iterations, (int, np.integer)) or self.repair_iterations < 0:
            bad("repair_iterations", self.repair_iterations, "must be an integer >= 0")
        if self.solve_delay_steps < 0:
            bad("solve_delay_steps", self.solve_delay_steps, "must be >= 0")
        for name in ("eps_primal", "eps_dual", "active_tol", "slack_linear", "slack_quadratic"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                bad(name, v, "must be a finite number >= 0")
        if self.slack_quadratic <= 0:
            bad("slack_quadratic", self.slack_quadratic, "must be > 0")
        n, m = self.n, self.m
        if self.state_constraints.dim != n:
            bad("state_constraints", self.state_constraints.dim, f"must act on {n} states")
        if self.input_constraints.dim != m:
            bad("input_constraints", self.input_constraints.dim, f"must act on {m} inputs")
        set_ = object.__setattr__
        q = _as_matrix("q", self.q, n)
        r = _as_matrix("r", self.r, m)
        if np.linalg.eigvalsh(q)[0] < 0:
            bad("q", self.q, "must be positive semidefinite")
        if np.linalg.eigvalsh(r)[0] <= 0:
            bad("r", self.r, "must be positive definite")
        set_(self, "q", q)
        set_(self, "r", r)
        w = _as_matrix("process_noise", self.process_noise, n)
        if np.linalg.eigvalsh(w)[0] < -1e-15:
            bad("process_noise", self.process_noise, "must be positive semidefinite")
        set_(self, "process_noise", w)
        c = np.eye(n) if self.meas_matrix is None else np.atleast_2d(
            np.asarray(self.meas_matrix, dtype=float))
        if c.shape[1] != n or not np.all(np.isfinite(c)):
            bad("meas_matrix", self.meas_matrix, f"must be a finite (p, {n}) matrix")
        set_(self, "meas_matrix", c)
        v = _as_matrix("meas_noise", self.meas_noise, c.shape[0])
        if c.shape[0] and np.linalg.eigvalsh(v)[0] <= 0:
            bad("meas_noise", self.meas_noise, "must be positive definite")
        set_(self, "meas_noise", v)
        if self.fallback_cov is not None:
            fc = _as_matrix("fallback_cov", self.fallback_cov, n)
            if np.linalg.eigvalsh(fc)[0] < 0:
                bad("fallback_cov", self.fallback_cov, "must be positive semidefinite")
            set_(self, "fallback_cov", fc)
        if self.uncertainty == "fixed" and self.fixed_delta_x is None:
            bad("fixed_delta_x", None, "is required when uncertainty is 'fixed'")
        # Converted whenever given (one settings object serves every mode via for_mode).
        if self.fixed_delta_x is not None:
            dx = _broadcast("fixed_delta_x", self.fixed_delta_x, n)
            if not np.all(np.isfinite(dx)) or np.any(dx < 0):
                bad("fixed_delta_x", self.fixed_delta_x, "must be finite and >= 0")
            set_(self, "fixed_delta_x", dx)
        if self.fixed_delta_u is not None:
            du = _broadcast("fixed_delta_u", self.fixed_delta_u, m)
            if not np.all(np.isfinite(du)) or np.any(du < 0):
                bad("fixed_delta_u", self.fixed_delta_u, "must be finite and >= 0")
            set_(self, "fixed_delta_u", du)
        if self.tube not in TUBES:
            bad("tube", self.tube, f"must be one of {', '.join(TUBES)}")

    def for_mode(self, mode: str, **overrides) -> EPCSettings:
        """These settings turned into one of the compared controllers (DESIGN.md 2, end).

        robust-epc: database + belief propagation; epc: database, no tightening;
        rmpc: the robust QP solved online every cycle at the intermediate horizon with slack;
        fixed-bound: database + a fixed bound (``fixed_delta_x``); reactive: LQR/PD feedback
        with disturbance compensation (no constraints but input saturation).
        """
        presets = {
            "robust-epc": {"controller": "experience", "uncertainty": "belief"},
            "epc": {"controller": "experience", "uncertainty": "none"},
            "rmpc": {"controller": "online-qp", "uncertainty": "belief",
                     "horizon": self.intermediate_horizon, "online_backend": "osqp"},
            "fixed-bound": {"controller": "experience", "uncertainty": "fixed"},
            "reactive": {"controller": "reactive", "uncertainty": "none"},
        }
        if mode not in presets:
            raise ValueError(f"controller mode must be one of {', '.join(MODES)}, got {mode!r}")
        return dataclasses.replace(self, **{**presets[mode], **overrides})
