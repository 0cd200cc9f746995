"""Polytopic constraints G z <= g in absolute coordinates (eq. 5), with row names.

State rows constrain x_{k+1} (k = 0..N-1), input rows constrain u^S_k. Box constraints are the
common case; ``Polytope.box_bounds`` recognises rows with a single nonzero so that projection
(eq. 19) is a clip and emptiness is a comparison.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Polytope:
    """Half-planes ``G z <= g``.

    Attributes
    ----------
    G : ndarray, shape (r, d)
    g : ndarray, shape (r,)
    names : tuple[str, ...], length r
    """

    G: np.ndarray
    g: np.ndarray
    names: tuple[str, ...] = field(default=())

    def __post_init__(self):
        G = np.atleast_2d(np.asarray(self.G, dtype=float))
        g = np.asarray(self.g, dtype=float).reshape(-1)
        if G.shape[0] != g.shape[0]:
            raise ValueError(f"constraint rows: G has {G.shape[0]} rows but g has {g.shape[0]}")
        if not np.all(np.isfinite(G)) or np.any(np.isnan(g)):
            raise ValueError("constraint matrix G must be finite and g must not be NaN")
        names = tuple(self.names) or tuple(f"row{i}" for i in range(G.shape[0]))
        if len(names) != G.shape[0]:
            raise ValueError(f"constraint names: {len(names)} names for {G.shape[0]} rows")
        object.__setattr__(self, "G", G)
        object.__setattr__(self, "g", g)
        object.__setattr__(self, "names", names)

    @property
    def rows(self) -> int:
        return self.G.shape[0]

    @property
    def dim(self) -> int:
        return self.G.shape[1]

    @staticmethod
    def empty(dim: int) -> Polytope:
        return Polytope(np.zeros((0, dim)), np.zeros(0), ())

    @staticmethod
    def box(dim: int, bounds: dict[int, tuple[float, float]], labels=None) -> Polytope:
        """Rows ``z_i <= hi`` and ``-z_i <= -lo`` for each ``i: (lo, hi)`` (inf skips a side)."""
        G, g, names = [], [], []
        for i, (lo, hi) in sorted(bounds.items()):
            if not (0 <= i < dim):
                raise ValueError(f"box bound index {i} outside 0..{dim - 1}")
            if lo > hi:
                raise ValueError(f"box bound for index {i}: lower {lo} > upper {hi}")
            label = labels[i] if labels else f"z{i}"
            if np.isfinite(hi):
                row = np.zeros(dim)
                row[i] = 1.0
                G.append(row)
                g.append(hi)
                names.append(f"{label}<=")
            if np.isfinite(lo):
                row = np.zeros(dim)
                row[i] = -1.0
                G.append(row)
                g.append(-lo)
                names.append(f"{label}>=")
        if not G:
            return Polytope.empty(dim)
        return Polytope(np.array(G), np.array(g), tuple(names))

    def contains(self, z: np.ndarray, g: np.ndarray | None = None, tol: float = 0.0) -> bool:
        gg = self.g if g is None else g
        return bool(np.all(self.G @ z <= gg + tol))

    def box_bounds(self):
        """If every row has exactly one nonzero: (lo (d,), hi (d,)) per coordinate, else None."""
        if self.rows == 0:
            return np.full(self.dim, -np.inf), np.full(self.dim, np.inf)
        nz = self.G != 0.0
        if not np.all(nz.sum(axis=1) == 1):
            return None
        return self._box_from(self.g)

    def _box_from(self, g: np.ndarray):
        lo = np.full(self.dim, -np.inf)
        hi = np.full(self.dim, np.inf)
        for j in range(self.rows):
            i = int(np.flatnonzero(self.G[j])[0])
            coef = self.G[j, i]
            bound = g[j] / coef
            if coef > 0:
                hi[i] = min(hi[i], bound)
            else:
                lo[i] = max(lo[i], bound)
        return lo, hi

    def box_pairs(self, partial: bool = False):
        """For box rows: (upper_rows, upper_coef, lower_rows, lower_coef) pairing each upper
        row with each lower row of the same coordinate (emptiness test: g_up/c_up < g_lo/c_lo,
        with c_lo < 0). None if the set is not a box; with ``partial`` the single-coordinate
        rows of any polytope are paired (None if there are none)."""
        if self.rows == 0 or not (partial or self.is_box()):
            return None
        up, cu, lo, cl = [], [], [], []
        single = (self.G != 0.0).sum(axis=1) == 1
        col = [int(np.flatnonzero(self.G[j])[0]) if single[j] else -1 - j
               for j in range(self.rows)]
        for j in range(self.rows):
            for k in range(self.rows):
                if col[j] == col[k] and col[j] >= 0 and self.G[j, col[j]] > 0 > self.G[k, col[k]]:
                    up.append(j)
                    cu.append(self.G[j, col[j]])
                    lo.append(k)
                    cl.append(self.G[k, col[k]])
        if not up:
            return None
        return (np.array(up), np.array(cu), np.array(lo), np.array(cl))

    def is_box(self) -> bool:
        return self.rows == 0 or bool(np.all((self.G != 0.0).sum(axis=1) == 1))
