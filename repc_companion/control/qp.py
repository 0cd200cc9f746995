"""QP backends for min 1/2 z'Hz + h'z s.t. Gamma z <= gamma (eq. 12).

``DaqpBackend``: exact dual active-set solver, hot-started (its working set persists between
solves of the same (H, Gamma)); gives exact active sets. ``OsqpBackend``: operator splitting,
warm-started, polished; the independent reference and the R-MPC baseline's option.
Both are set up once per (H, Gamma) and then only take new vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_NEG_INF = -1e30


@dataclass
class QPSolution:
    """z (nz,), lam (rows,) >= 0 for active upper rows, ok flag, status text, iterations."""

    z: np.ndarray
    lam: np.ndarray
    ok: bool
    status: str
    iterations: int = 0


class DaqpBackend:
    name = "daqp"

    def __init__(self, primal_tol: float = 1e-9, dual_tol: float = 1e-12, iter_limit: int = 1000):
        import daqp  # local: keeps the control package importable without the solver

        self._daqp = daqp
        self._model = None
        self._settings = {"primal_tol": primal_tol, "dual_tol": dual_tol,
                          "iter_limit": iter_limit}
        self._rows = 0
        self._key = None

    def setup(self, H, Gamma, key=None):
        """(Re)allocate the workspace for a new (H, Gamma); ``key`` skips redundant setups."""
        if key is not None and key == self._key and self._model is not None:
            return
        self._key = key
        self._H = np.ascontiguousarray(H, dtype=float)
        self._A = np.ascontiguousarray(Gamma, dtype=float)
        self._rows = self._A.shape[0]
        self._blower = np.full(self._rows, _NEG_INF)
        self._sense = np.zeros(self._rows, dtype=np.int32)
        self._model = None
        self._nz = self._H.shape[0]

    def solve(self, h, gamma) -> QPSolution:
        h = np.ascontiguousarray(h, dtype=float)
        gamma = np.ascontiguousarray(gamma, dtype=float)
        if self._model is None:
            model = self._daqp.Model()
            exitflag, _ = model.setup(self._H, h, self._A, gamma, self._blower, self._sense)
            if exitflag < 0:
                return QPSolution(np.zeros(self._nz), np.zeros(self._rows), False,
                                  f"daqp setup failed ({exitflag})")
            s = model.settings
            s.update(self._settings)
            model.settings = s
            self._model = model
        else:
            self._model.update(f=h, bupper=gamma)
        z, _fval, exitflag, info = self._model.solve()
        ok = exitflag >= 1
        lam = np.asarray(info["lam"], dtype=float) if ok else np.zeros(self._rows)
        z = np.asarray(z, dtype=float)
        if not ok:
            self._model = None  # next solve starts from a fresh workspace
        return QPSolution(z, lam, ok, "solved" if ok else f"daqp exitflag {exitflag}",
                          int(info.get("iterations", 0)))


class OsqpBackend:
    name = "osqp"

    def __init__(self, eps: float = 1e-5, polish: bool = False, max_iter: int = 4000):
        import osqp
        import scipy.sparse as sp

        self._osqp = osqp
        self._sp = sp
        self._opts = {"eps_abs": eps, "eps_rel": eps, "polishing": polish,
                      "warm_starting": True, "verbose": False, "max_iter": max_iter}
        self._solver = None
        self._key = None

    def setup(self, H, Gamma, key=None):
        if key is not None and key == self._key and self._solver is not None:
            return
        self._key = key
        self._P = self._sp.triu(self._sp.csc_matrix(H), format="csc")
        self._A = self._sp.csc_matrix(Gamma)
        self._rows = Gamma.shape[0]
        self._nz = H.shape[0]
        self._lower = np.full(self._rows, -np.inf)
        self._solver = None

    def solve(self, h, gamma) -> QPSolution:
        h = np.asarray(h, dtype=float)
        gamma = np.asarray(gamma, dtype=float)
        if not (np.isfinite(h).all() and np.isfinite(gamma).all()
                and np.abs(h).max(initial=0.0) < 1e15 and np.abs(gamma).max(initial=0.0) < 1e15):
            return QPSolution(np.zeros(self._nz), np.zeros(self._rows), False, "bad QP data")
        if self._solver is None:
            s = self._osqp.OSQP()
            s.setup(self._P, h, self._A, self._lower, gamma, **self._opts)
            self._solver = s
        elif self._solver.update(q=h, u=gamma) not in (None, 0):
            self._solver = None  # the update was refused: never solve stale data
            return QPSolution(np.zeros(self._nz), np.zeros(self._rows), False, "update refused")
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        ok = status in ("solved", "solved inaccurate") and np.all(np.isfinite(res.x))
        if not ok:
            self._solver = None  # a diverged iterate must not warm-start the next solve
        lam = np.maximum(np.asarray(res.y, dtype=float), 0.0) if ok else np.zeros(self._rows)
        z = np.asarray(res.x, dtype=float) if ok else np.zeros(self._nz)
        return QPSolution(z, lam, ok, status, int(res.info.iter))


def make_backend(name: str, **kwargs):
    if name == "daqp":
        return DaqpBackend(**kwargs)
    if name == "osqp":
        return OsqpBackend(**kwargs)
    raise ValueError(f"qp backend must be 'daqp' or 'osqp', got {name!r}")
