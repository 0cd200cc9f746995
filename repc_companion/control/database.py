"""The experience database of Robust EPC (paper sect. 2.3 eqs. 13-16, sect. 2.5, Alg. 1).

An entry is an active set ``a`` (row indices of Gamma) plus metadata. For the current QP
(H, h, Gamma, gamma) the entry's controller solves

    [H  Gamma_a^T; Gamma_a  0] [u; lambda_a] = [-h; gamma_a]            (eqs. 14, 16)

It is optimal iff lambda_a >= -eps_dual and Gamma_i u <= gamma_i + eps_primal for i not in a.
With u_unc = -H^-1 h, r = Gamma u_unc - gamma and the dual Gram matrix G = Gamma H^-1 Gamma^T
(cached per model version by ``CondensedProblem``):

    lambda_a = (G_aa)^-1 r_a,   Gamma u - gamma = r - G_:a lambda_a,
    u = u_unc - H^-1 Gamma_a^T lambda_a

so a query touches only vectors. Entries are grouped into size buckets whose (G_aa)^-1 are
stacked, so the dual test of every entry is one batched product; the primal test (Gamma-sized)
runs only for dual-feasible entries, in decreasing importance. The last hit and its time-shifted
active set are tried before any scan (consecutive QPs mostly share them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from repc_companion.control.condensed import CondensedProblem

# Few, coarse size classes: one batched product per class costs less than the padding.
_BUCKET_SIZES = (0, 12, 32, 64, 128)


@dataclass
class Entry:
    """One stored controller: an active set and its bookkeeping."""

    id: int
    active: tuple[int, ...]
    importance: float
    created: float
    hits: int = 0

    def to_dict(self) -> dict:
        return _entry_dict(*self.row())

    def row(self) -> tuple[int, tuple[int, ...], float, int, float]:
        """(id, active, importance, hits, created)."""
        return (self.id, self.active, self.importance, self.hits, self.created)


def _entry_dict(entry_id: int, active: tuple[int, ...], importance: float, hits: int,
                created: float) -> dict:
    return {"id": entry_id, "active": list(active), "importance": importance,
            "created": created, "hits": hits}


@dataclass(frozen=True)
class DatabaseSnapshot:
    """The table at one moment, taken cheaply between cycles (one tuple per entry, nothing
    converted); :meth:`to_dict` builds what ``ExperienceDatabase.to_dict`` gives, in another
    thread. ``rows``: :meth:`Entry.row` per entry, any order."""

    next_id: int
    rows: tuple[tuple[int, tuple[int, ...], float, int, float], ...]

    def to_dict(self) -> dict:
        rows = sorted(self.rows, key=lambda r: -r[2])      # decreasing importance
        return {"next_id": self.next_id, "entries": [_entry_dict(*r) for r in rows]}


@dataclass
class QueryResult:
    """Outcome of one database query.

    hit : an entry (or a derived time-shifted set, then stored) is optimal
    entry_id : the entry applied, -1 on a miss
    u : (Nm,) optimal input sequence in deviations (None on a miss)
    derived : the hit came from the time-shifted last active set, which is now stored
    dual_checks, primal_checks : how many entries were tested
    """

    hit: bool
    entry_id: int = -1
    u: np.ndarray | None = None
    lam: np.ndarray | None = None
    derived: bool = False
    dual_checks: int = 0
    primal_checks: int = 0


class _Bucket:
    """Entries of one padded size with their stacked (G_aa)^-1, kept in preallocated arrays:
    adding or removing an entry touches one slot (no restacking in the loop)."""

    def __init__(self, size: int, pad: int):
        self.size = size
        self.count = 0
        self.ids: list[int] = []
        self.pos: dict[int, int] = {}
        self.pad = pad
        self._alloc(8)
        self.dirty = False          # True: factors invalid (model version changed)

    def _alloc(self, cap: int):
        n = self.count
        old = (self.idx[:n], self.minv[:n], self.lens[:n], self.imp[:n]) if n else None
        self.idx = np.full((cap, self.size), self.pad, dtype=np.int64)
        self.minv = np.zeros((cap, self.size, self.size))
        self.lens = np.zeros(cap, dtype=np.int64)
        self.imp = np.zeros(cap)           # importance, mirrored for the vectorized scan
        if old is not None:
            self.idx[:n], self.minv[:n], self.lens[:n], self.imp[:n] = old

    def add(self, eid: int, active: tuple[int, ...], minv_block, importance: float = 0.0):
        if self.count == self.idx.shape[0]:
            self._alloc(2 * self.idx.shape[0])
        i = self.count
        k = len(active)
        self.idx[i] = self.pad
        self.idx[i, :k] = active
        self.lens[i] = k
        self.imp[i] = importance
        self.minv[i] = np.eye(self.size)
        if minv_block is not None:
            self.minv[i, :k, :k] = minv_block
        self.ids.append(eid)
        self.pos[eid] = i
        self.count += 1

    def remove(self, eid: int):
        i = self.pos.pop(eid)
        last = self.count - 1
        if i != last:
            moved = self.ids[last]
            self.idx[i], self.minv[i], self.lens[i] = self.idx[last], self.minv[last], \
                self.lens[last]
            self.imp[i] = self.imp[last]
            self.ids[i] = moved
            self.pos[moved] = i
        self.ids.pop()
        self.count -= 1

    def repad(self, pad: int):
        """A new problem may have another row count: move the padding index."""
        if pad != self.pad:
            for i in range(self.count):
                self.idx[i, self.lens[i]:] = pad
            self.idx[self.count:] = pad
            self.pad = pad


def _bucket_size(k: int) -> int:
    for s in _BUCKET_SIZES:
        if k <= s:
            return s
    return int(2 ** np.ceil(np.log2(k)))


class ExperienceDatabase:
    """Active-set controller table with importance ordering and bounded capacity.

    Parameters
    ----------
    capacity : maximum number of entries (least important evicted)
    eps_primal, eps_dual : KKT tolerances
    dependence_tol : relative pivot below which active rows count as linearly dependent
    max_primal_checks : bound on primal tests per query (bounded query time)
    repair_iterations : active-set steps tried from the last hit before declaring a miss
        (0: the paper's plain database)
    """

    def __init__(self, capacity: int = 300, eps_primal: float = 1e-8, eps_dual: float = 1e-9,
                 dependence_tol: float = 1e-9, max_primal_checks: int = 64,
                 repair_iterations: int = 0):
        if capacity < 1:
            raise ValueError(f"database capacity must be >= 1, got {capacity!r}")
        if not (eps_primal >= 0 and eps_dual >= 0):
            raise ValueError(f"KKT tolerances must be >= 0, got {eps_primal!r}, {eps_dual!r}")
        self.capacity = int(capacity)
        self.eps_primal = float(eps_primal)
        self.eps_dual = float(eps_dual)
        self.dependence_tol = float(dependence_tol)
        self.max_primal_checks = int(max_primal_checks)
        self._entries: dict[int, Entry] = {}
        self._by_set: dict[tuple[int, ...], int] = {}
        self._next_id = 0
        self._buckets: dict[int, _Bucket] = {}
        self._prob: CondensedProblem | None = None
        self._gram_ext: np.ndarray | None = None
        self._r_ext: np.ndarray | None = None
        self._fac: dict[int, tuple] = {}  # entry -> cached factors, per model version
        self.repair_iterations = int(repair_iterations)
        self.last_hit: int = -1
        self.changes = 0  # bumps whenever entries are added/evicted (telemetry "db on change")
        self.clock = 0.0  # importance time: see tick()

    # ----------------------------------------------------------------- bookkeeping
    def __len__(self) -> int:
        return len(self._entries)

    def entries(self) -> list[Entry]:
        """Entries in decreasing importance."""
        return sorted(self._entries.values(), key=lambda e: -e.importance)

    def get(self, entry_id: int) -> Entry | None:
        return self._entries.get(entry_id)

    def find(self, active) -> int:
        return self._by_set.get(tuple(sorted(int(i) for i in active)), -1)

    def set_problem(self, prob: CondensedProblem) -> None:
        """Attach the problem of the current model version (invalidates stacked factors)."""
        if prob is self._prob:
            return
        self._prob = prob
        rows = prob.rows
        g = np.zeros((rows + 1, rows + 1))
        g[:rows, :rows] = prob.Gram
        g[rows, rows] = 1.0
        self._gram_ext = g
        self._r_ext = np.zeros(rows + 1)
        self._fac.clear()
        for b in self._buckets.values():
            b.repad(rows)
            b.dirty = True

    def prepare(self) -> None:
        """Compute every entry's factors for the current problem now (after a load or a
        model change) instead of in the first queries."""
        if self._prob is None:
            return
        for b in self._buckets.values():
            if b.dirty:
                self._rebuild(b)
        for eid in self._entries:
            self._factor(eid)

    def _bucket_remove(self, entry: Entry) -> None:
        self._buckets[_bucket_size(len(entry.active))].remove(entry.id)

    def _block_inverse(self, active) -> np.ndarray | None:
        if self._prob is None or len(active) == 0:
            return None
        idx = np.asarray(active, dtype=np.int64)
        block = self._prob.Gram[np.ix_(idx, idx)]
        try:
            return np.linalg.inv(block)
        except np.linalg.LinAlgError:
            return np.linalg.pinv(block)

    def _bucket_add(self, entry: Entry) -> None:
        s = _bucket_size(len(entry.active))
        pad = self._prob.rows if self._prob is not None else 0
        b = self._buckets.get(s)
        if b is None:
            b = self._buckets[s] = _Bucket(s, pad)
            b.dirty = self._prob is None
        b.add(entry.id, entry.active, None if b.dirty else self._block_inverse(entry.active),
              entry.importance)

    def _rebuild(self, b: _Bucket) -> None:
        """Recompute every factor of a bucket (after a model change), batched."""
        E, size = b.count, b.size
        if E and size:
            idx = b.idx[:E]
            blocks = self._gram_ext[idx[:, :, None], idx[:, None, :]]
            valid = np.arange(size)[None, :] < b.lens[:E, None]
            both = valid[:, :, None] & valid[:, None, :]
            blocks = np.where(both, blocks, np.eye(size)[None])
            try:
                b.minv[:E] = np.linalg.inv(blocks)
            except np.linalg.LinAlgError:
                b.minv[:E] = np.stack([np.linalg.pinv(blk) for blk in blocks])
        b.dirty = False

    # ----------------------------------------------------------------- KKT tests
    def factors(self, eid: int):
        """(idx int64 (k,), (G_aa)^-1 (k, k), G[:, a] (rows, k), H^-1 Gamma_a^T (Nm, k)) of an
        entry for the current problem, contiguous; cached until the problem changes."""
        return self._factor(eid)

    def _factor(self, eid: int):
        """(idx, (G_aa)^-1, G[:, a], H^-1 Gamma_a^T) of an entry for the current model."""
        f = self._fac.get(eid)
        if f is None:
            idx = np.asarray(self._entries[eid].active, dtype=np.int64)
            prob = self._prob
            minv = self._block_inverse(idx)
            if minv is None:                  # the empty active set
                minv = np.zeros((0, 0))
            f = (idx, np.ascontiguousarray(minv), np.ascontiguousarray(prob.Gram[:, idx]),
                 np.ascontiguousarray(prob.W[:, idx]))
            self._fac[eid] = f
        return f

    def _primal_ok(self, r, idx, cols, lam) -> bool:
        if idx.size:
            s = r - cols @ lam
            s[idx] = 0.0
            return bool(s.max() <= self.eps_primal)
        return bool(r.max(initial=-np.inf) <= self.eps_primal)

    def check_set(self, active, u_unc: np.ndarray, r: np.ndarray, prob=None):
        """KKT test of an arbitrary active set against the current problem (or ``prob``, e.g.
        the problem a delayed solve was made for). Returns (optimal, u or None, lam or None)."""
        idx = np.asarray(active, dtype=np.int64)
        prob = self._prob if prob is None else prob
        if idx.size:
            block = prob.Gram[np.ix_(idx, idx)]
            try:
                lam = np.linalg.solve(block, r[idx])
            except np.linalg.LinAlgError:
                return False, None, None
            if not lam.min() >= -self.eps_dual:  # also rejects NaN
                return False, None, None
            if not self._primal_ok(r, idx, prob.Gram[:, idx], lam):
                return False, None, None
            return True, u_unc - prob.W[:, idx] @ lam, lam
        if not self._primal_ok(r, idx, None, idx):
            return False, None, None
        return True, u_unc.copy(), np.zeros(0)

    def _check_entry(self, eid: int, u_unc, r):
        idx, minv, cols, wcols = self._factor(eid)
        if idx.size:
            lam = minv @ r[idx]
            if not lam.min() >= -self.eps_dual:
                return False, None, None
            if not self._primal_ok(r, idx, cols, lam):
                return False, None, None
            return True, u_unc - wcols @ lam, lam
        if not self._primal_ok(r, idx, cols, idx):
            return False, None, None
        return True, u_unc.copy(), np.zeros(0)

    def _repair(self, start, u_unc, r, iterations: int):
        """A few primal-dual active-set steps from a known active set (beyond the paper: turns
        a near miss into the exact optimum without a QP solve). Each step drops the most
        negative multiplier or adds the most violated row. Returns (active, u, lam) or None."""
        prob = self._prob
        a = [int(i) for i in start]
        for _ in range(iterations):
            idx = np.asarray(a, dtype=np.int64)
            if idx.size:
                try:
                    lam = np.linalg.solve(prob.Gram[np.ix_(idx, idx)], r[idx])
                except np.linalg.LinAlgError:
                    return None
                j = int(np.argmin(lam))
                if not lam[j] >= -self.eps_dual:
                    if not np.isfinite(lam[j]):
                        return None
                    a.pop(j)
                    continue
                s = r - prob.Gram[:, idx] @ lam
                s[idx] = -np.inf
            else:
                lam = np.zeros(0)
                s = r
            j = int(np.argmax(s))
            if s[j] <= self.eps_primal:
                u = u_unc - prob.W[:, idx] @ lam if idx.size else u_unc.copy()
                return tuple(sorted(a)), u, lam
            a.append(j)
        return None

    # ----------------------------------------------------------------- query
    def query(self, h: np.ndarray, gamma: np.ndarray, now: float,
              try_shifted: bool = True) -> QueryResult:
        """Find an optimal stored controller for the QP (H, h, Gamma, gamma) (Alg. 1, 8-15);
        a derived set (time-shifted or repaired) is stored and reported as a hit."""
        kind, what, u, lam, checks, pchecks = self._search(h, gamma, try_shifted)
        if kind == "entry":
            return self._hit(self._entries[what], u, lam, now, checks, pchecks)
        if kind == "derived":
            new_id, _ = self.add(what, now)
            res = self._hit(self._entries[new_id], u, lam, now, checks, pchecks)
            res.derived = True
            return res
        return QueryResult(False, dual_checks=checks, primal_checks=pchecks)

    def find_optimal(self, h: np.ndarray, gamma: np.ndarray) -> tuple[int, tuple | None]:
        """``query`` without its effects (no importance, no hit count, nothing stored): the
        entry id ``query`` would apply, or (-1, the derived active set it would store), or
        (-1, None) on a miss. For looking ahead (``RobustEPC.prepare_next``)."""
        kind, what, *_ = self._search(h, gamma, True)
        if kind == "entry":
            return what, None
        return -1, (what if kind == "derived" else None)

    def _addable(self, key: tuple[int, ...]) -> bool:
        """``add`` would store this (new) set: its rows exist and are independent."""
        prob = self._prob
        return (prob is None or all(0 <= i < prob.rows for i in key)) and \
            self.is_independent(key)

    def _search(self, h, gamma, try_shifted: bool):
        """The search of ``query``, side-effect free. Returns (kind, what, u, lam, dual
        checks, primal checks) with kind "entry" (what: its id), "derived" (what: the active
        set to store) or "miss"."""
        prob = self._prob
        z = prob.P_unc @ h                      # [u_unc; Gamma u_unc] in one product
        u_unc = z[: prob.nu]
        r = z[prob.nu:] - gamma
        checks = 0
        # 1. The last hit, then its time shift (the active set one step later).
        last = self._entries.get(self.last_hit)
        if last is not None:
            checks += 1
            ok, u, lam = self._check_entry(last.id, u_unc, r)
            if ok:
                return "entry", last.id, u, lam, checks, 0
            if try_shifted:
                for keep_tail in (True, False):
                    shifted = tuple(int(i) for i in prob.shift_rows(last.active, keep_tail))
                    eid = self._by_set.get(shifted, -1)
                    checks += 1
                    if eid >= 0:
                        ok, u, lam = self._check_entry(eid, u_unc, r)
                        if ok:
                            return "entry", eid, u, lam, checks, 0
                    else:
                        ok, u, lam = self.check_set(shifted, u_unc, r)
                        if ok and self._addable(shifted):
                            return "derived", shifted, u, lam, checks, 0
        # 2. Batched dual test of every entry; primal tests of the dual-feasible ones, those
        # whose active set covers most of the rows the unconstrained optimum violates first,
        # then in decreasing importance. (The QP is strictly convex: every optimal entry gives
        # the same u, so the order only decides which index is reported.)
        r_ext = self._r_ext
        r_ext[:-1] = r
        violated = r_ext > self.eps_primal
        n_viol = int(violated.sum())
        parts = []          # (bucket, positions, lam rows, uncovered, importance)
        for b in self._buckets.values():
            E = b.count
            if not E:
                continue
            if b.dirty:
                self._rebuild(b)
            if b.size:
                idx = b.idx[:E]
                lam_all = np.matmul(b.minv[:E], r_ext[idx][:, :, None])[:, :, 0]
                sel = np.flatnonzero(lam_all.min(axis=1) >= -self.eps_dual)
                if sel.size:
                    unc = n_viol - violated[idx[sel]].sum(axis=1)
                    parts.append((b, sel, lam_all[sel], unc, b.imp[sel]))
            else:
                sel = np.arange(E)
                parts.append((b, sel, np.zeros((E, 0)), np.full(E, n_viol), b.imp[:E]))
        checks += len(self._entries)
        n_cand = sum(p[1].size for p in parts)
        if n_cand:
            unc = np.concatenate([p[3] for p in parts])
            imp = np.concatenate([p[4] for p in parts])
            which = np.concatenate([np.full(p[1].size, i) for i, p in enumerate(parts)])
            row = np.concatenate([np.arange(p[1].size) for p in parts])
            order = np.lexsort((-imp, unc))[: self.max_primal_checks]
            for j, c in enumerate(order):
                b, sel, lam_rows, _u, _i = parts[which[c]]
                pos = sel[row[c]]
                eid = b.ids[pos]
                lam = lam_rows[row[c], : b.lens[pos]]
                idx, _minv, cols, wcols = self._factor(eid)
                if self._primal_ok(r, idx, cols, lam):
                    u = u_unc - wcols @ lam if idx.size else u_unc.copy()
                    return "entry", eid, u, lam, checks, j + 1
        # 3. Repair: a few active-set steps from the last hit's set (bounded).
        if last is not None and self.repair_iterations > 0:
            fixed = self._repair(last.active, u_unc, r, self.repair_iterations)
            if fixed is not None and (fixed[0] in self._by_set or self._addable(fixed[0])):
                return "derived", fixed[0], fixed[1], fixed[2], checks, n_cand
        return "miss", None, None, None, checks, min(n_cand, self.max_primal_checks)

    def _hit(self, e: Entry, u, lam, now, dual_checks, primal_checks) -> QueryResult:
        self.touch(e, now)
        return QueryResult(True, e.id, u, lam, dual_checks=dual_checks,
                           primal_checks=primal_checks)

    def touch(self, e: Entry, now) -> None:
        """Book a hit of ``e`` at ``now``: its importance (Alg. 1 line 11), hit count and the
        last hit (the compiled hit path calls this; ``_hit`` also forms the query result)."""
        e.importance = float(now)  # Alg. 1 line 11
        b = self._buckets[_bucket_size(len(e.active))]
        b.imp[b.pos[e.id]] = e.importance
        e.hits += 1
        self.last_hit = e.id

    # ----------------------------------------------------------------- insertion
    def independent_subset(self, active, lam=None) -> tuple[int, ...]:
        """Largest linearly independent subset of ``active`` (pivoted QR of L^-1 Gamma_a^T),
        preferring rows with larger multipliers."""
        idx = np.asarray(active, dtype=np.int64)
        if idx.size == 0:
            return ()
        if lam is not None:
            idx = idx[np.argsort(-np.asarray(lam), kind="stable")]
        prob = self._prob
        v = prob.LinvGT[:, idx]
        _q, rr, piv = scipy.linalg.qr(v, mode="economic", pivoting=True)
        d = np.abs(np.diag(rr))
        if d.size == 0 or d[0] == 0:
            return ()
        rank = int(np.sum(d > self.dependence_tol * d[0]))
        return tuple(sorted(int(i) for i in idx[piv[:rank]]))

    def is_independent(self, active) -> bool:
        """Rows of Gamma_a linearly independent <=> G_aa = Gamma_a H^-1 Gamma_a^T positive
        definite: a Cholesky factorization with a relative pivot floor (k x k, cheap)."""
        idx = np.asarray(active, dtype=np.int64)
        if idx.size == 0:
            return True
        block = self._prob.Gram[np.ix_(idx, idx)]
        try:
            chol = np.linalg.cholesky(block)
        except np.linalg.LinAlgError:
            return False
        # Forming G squares the conditioning, so the floor is 1e-12 relative on the pivots
        # (rows with cond(Gamma_a L^-T) > 1e6 count as dependent).
        d = np.diagonal(chol) ** 2
        return bool(d.min() > 1e-12 * max(float(np.diagonal(block).max()), 1e-300))

    def add(self, active, now: float) -> tuple[int, str]:
        """Store an active set (Alg. 1 lines 20-23). Returns (entry id or -1, reason)."""
        key = tuple(sorted(int(i) for i in active))
        if key in self._by_set:
            return self._by_set[key], "exists"
        if self._prob is not None:
            if any(i < 0 or i >= self._prob.rows for i in key):
                return -1, "row index outside the problem"
            if not self.is_independent(key):
                return -1, "linearly dependent active rows"
        if len(self._entries) >= self.capacity:
            victim = min(self._entries.values(), key=lambda e: e.importance)
            self.remove(victim.id)
        e = Entry(self._next_id, key, float(now), float(now))
        self._next_id += 1
        self._entries[e.id] = e
        self._by_set[key] = e.id
        self._bucket_add(e)
        self.changes += 1
        return e.id, "added"

    def remove(self, entry_id: int) -> None:
        e = self._entries.pop(entry_id)
        del self._by_set[e.active]
        self._fac.pop(entry_id, None)
        self._bucket_remove(e)
        if self.last_hit == entry_id:
            self.last_hit = -1
        self.changes += 1

    def clear(self) -> None:
        for eid in list(self._entries):
            self.remove(eid)

    # ----------------------------------------------------------------- state
    def to_dict(self) -> dict:
        return self.snapshot().to_dict()

    def rows(self) -> list[tuple[int, tuple[int, ...], float, int, float]]:
        """(id, active, importance, hits, created) per entry, in decreasing importance: the
        telemetry's ``db`` entries (``telemetry.schema.db_entries``)."""
        return [e.row() for e in self.entries()]

    def snapshot(self) -> DatabaseSnapshot:
        """The table now, for a save in another thread: a tuple per entry (about 25 us for
        300 entries, against 140 us for :meth:`to_dict`), converted there."""
        return DatabaseSnapshot(self._next_id, tuple(e.row() for e in self._entries.values()))

    def load_dict(self, data: dict) -> None:
        """Replace the table by ``data`` (from ``to_dict``). The table is validated first:
        on ``ValueError`` (duplicate ids or active sets, non-finite importance) it is left
        as it was. Importances stay comparable across restarts: the clock continues after
        the largest loaded importance."""
        entries = []
        ids, sets = set(), set()
        for d in data.get("entries", []):
            key = tuple(sorted(int(i) for i in d["active"]))
            e = Entry(int(d["id"]), key, float(d["importance"]), float(d["created"]),
                      int(d.get("hits", 0)))
            if not (np.isfinite(e.importance) and np.isfinite(e.created)):
                raise ValueError(f"entry {e.id}: importance/created must be finite")
            if e.id in ids:
                raise ValueError(f"duplicate entry id {e.id}")
            if key in sets:
                raise ValueError(f"duplicate active set in entry {e.id}")
            ids.add(e.id)
            sets.add(key)
            entries.append(e)
        self.clear()
        for e in sorted(entries, key=lambda e: e.importance):
            self._entries[e.id] = e
            self._by_set[e.active] = e.id
            self._bucket_add(e)
        self._next_id = max([int(data.get("next_id", 0))] + [e + 1 for e in self._entries])
        self.clock = max([self.clock] + [e.importance for e in entries])
        self.changes += 1

    def tick(self) -> float:
        """The importance clock (Alg. 1 line 11): one step per control cycle, continuing
        across restarts of a loaded table."""
        self.clock += 1.0
        return self.clock
