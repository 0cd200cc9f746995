"""New-controller solves off the control path (Alg. 1 lines 18-23).

On a miss the controller packs the QP vectors into a ``SolveRequest``; ``solve_request`` (pure,
thread- or process-safe, owns its backend) solves the full QP and extracts the active set; the
controller merges the ``SolveResult`` between cycles, re-checks it with the KKT test and stores
it. The daemon runs ``solve_request`` in a worker; offline simulation runs it inline or after a
configured delay.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SolveRequest:
    """The QP of one missed cycle: model version, H and Gamma (shared, read-only), vectors."""

    step: int
    version: int
    H: np.ndarray
    Gamma: np.ndarray
    h: np.ndarray
    gamma: np.ndarray
    problem: object = None  # the CondensedProblem it was made for (read-only), for merging


@dataclass(frozen=True)
class SolveResult:
    request: SolveRequest
    ok: bool
    active: tuple[int, ...]
    lam: np.ndarray
    z: np.ndarray
    status: str


class Solver:
    """A QP backend with its own workspace, for one worker."""

    def __init__(self, backend: str = "daqp", active_tol: float = 1e-9):
        from repc_companion.control.qp import make_backend

        self.backend = make_backend(backend)
        self.active_tol = active_tol

    def solve(self, req: SolveRequest) -> SolveResult:
        self.backend.setup(req.H, req.Gamma, key=req.version)
        sol = self.backend.solve(req.h, req.gamma)
        if not sol.ok:
            return SolveResult(req, False, (), sol.lam, sol.z, sol.status)
        scale = max(1.0, float(np.max(sol.lam, initial=0.0)))
        active = tuple(int(i) for i in np.flatnonzero(sol.lam > self.active_tol * scale))
        return SolveResult(req, True, active, sol.lam, sol.z, sol.status)
