"""Acceptance point 5: database bookkeeping, time-shifted sets and the database file."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

from repc_companion.control import persistence
from repc_companion.control.condensed import CondensedProblem
from repc_companion.control.database import ExperienceDatabase
from repc_companion.control.persistence import (
    DatabaseFileError,
    load_database,
    problem_signature,
    save_database,
)
from repc_companion.control.robust_epc import Estimate, RobustEPC
from repc_companion.control.solver_jobs import Solver, SolveRequest

from ._ctl import (
    G_M_S2,
    assert_u_close,
    double_integrator_ab,
    qp_reference,
    quad_model,
    quad_settings,
)

DT = 0.1


def _problem(N=8, dup=False):
    a, b = double_integrator_ab(DT)
    gx = np.array([[0.0, 1.0], [0.0, -1.0]] + ([[0.0, 1.0]] if dup else []))
    gu = np.array([[1.0], [-1.0]])
    q, r = np.diag([5.0, 0.5]), np.array([[0.1]])
    prob = CondensedProblem(a, b, q, r, q, N, gx, gu)
    lim_x = np.array([1.0, 1.0] + ([1.0] if dup else []))
    return prob, a, b, lim_x, np.array([2.0, 2.0])


def _vectors(prob, a, lim_x, lim_u, x0, target):
    N = prob.N
    ref = np.tile([target, 0.0], (N, 1))
    return prob.vectors(a @ x0 - x0, ref - x0, np.zeros(1), np.tile(lim_x, (N, 1)),
                        np.tile(lim_u, (N, 1)), x0, np.zeros(1))


def _active(prob, h, gamma):
    res = Solver("daqp").solve(SolveRequest(0, 0, prob.H, prob.Gamma, h, gamma))
    assert res.ok
    return res.active


# ---------------------------------------------------------------- importance and eviction
def test_eviction_removes_the_least_recently_used():
    prob, a, _b, lx, lu = _problem()
    db = ExperienceDatabase(capacity=3)
    db.set_problem(prob)
    sets = [(), (prob.N * prob.rx,), (prob.N * prob.rx + 1,)]   # {}, u0 <= , -u0 <=
    ids = [db.add(s_, now=float(t))[0] for t, s_ in enumerate(sets, start=1)]
    assert ids == [0, 1, 2] and len(db) == 3
    # A QP whose optimum is unconstrained -> only the empty set is optimal; hit at t = 10.
    h, gamma = _vectors(prob, a, lx, lu, np.zeros(2), 0.01)
    q = db.query(h, gamma, now=10.0)
    assert q.hit and q.entry_id == ids[0]
    e0 = db.get(ids[0])
    assert e0.importance == 10.0 and e0.hits == 1 and db.last_hit == ids[0]
    assert [e.id for e in db.entries()] == [ids[0], ids[2], ids[1]]
    # Full: the next add evicts the least important entry (id 1, t = 2), not the hit one.
    new_id, why = db.add((prob.N * prob.rx + 2,), now=11.0)
    assert why == "added" and len(db) == 3
    assert db.get(ids[1]) is None and db.get(ids[0]) is not None and db.get(ids[2]) is not None
    new2, _ = db.add((prob.N * prob.rx + 3,), now=12.0)
    assert db.get(ids[2]) is None and db.get(new_id) is not None and db.get(ids[0]) is not None
    assert db.find((prob.N * prob.rx + 3,)) == new2


def test_add_existing_and_invalid_rows():
    prob, *_ = _problem()
    db = ExperienceDatabase()
    db.set_problem(prob)
    eid, why = db.add((3, 1), 0.0)
    assert why == "added"
    assert db.add((1, 3), 5.0) == (eid, "exists")
    assert db.add((prob.rows,), 0.0)[0] == -1
    assert db.add((-1,), 0.0)[0] == -1


def test_dependent_active_sets_are_rejected():
    """Rows 0 and 2 of Gx are the same half-plane (v <= 1 twice): any set holding both copies
    at one stage is dependent; ``independent_subset`` keeps one and the rank."""
    prob, *_ = _problem(dup=True)
    db = ExperienceDatabase()
    db.set_problem(prob)
    k = 3
    dup = (k * prob.rx + 0, k * prob.rx + 2)
    eid, why = db.add(dup, 0.0)
    assert eid == -1 and why == "linearly dependent active rows"
    assert not db.is_independent(dup)
    sub = db.independent_subset((*dup, 5 * prob.rx + 1), lam=np.array([2.0, 1.0, 0.5]))
    assert len(sub) == 2 and db.is_independent(sub)
    assert (5 * prob.rx + 1) in sub
    # More rows than decision variables are always dependent.
    assert len(db.independent_subset(tuple(range(prob.rows)))) <= prob.nu
    assert db.add(tuple(range(prob.rows)), 0.0)[0] == -1


def test_shift_rows_semantics():
    """stage k -> k - 1 for state and input rows; stage 0 dropped; keep_tail repeats the last
    stage (checked against a (kind, stage, local) decoding of the row layout)."""
    prob, *_ = _problem(N=6)
    N, rx, ru = prob.N, prob.rx, prob.ru

    def decode(i):
        return ("x", i // rx, i % rx) if i < N * rx else ("u", (i - N * rx) // ru,
                                                          (i - N * rx) % ru)

    def encode(kind, stage, local):
        return stage * rx + local if kind == "x" else N * rx + stage * ru + local

    rng = np.random.default_rng(0)
    for _ in range(50):
        rows = np.unique(rng.choice(prob.rows, size=int(rng.integers(0, 8)), replace=False))
        for keep_tail in (False, True):
            exp = set()
            for i in rows:
                kind, stage, local = decode(int(i))
                if stage > 0:
                    exp.add(encode(kind, stage - 1, local))
                if keep_tail and stage == N - 1:
                    exp.add(encode(kind, stage, local))
            got = prob.shift_rows(rows, keep_tail)
            assert list(got) == sorted(exp), (rows, keep_tail)


def test_time_shifted_last_hit_is_derived_and_stored():
    """Noise-free loop against the velocity bound: the next QP's optimal set is the time shift
    of the last hit; the query finds it without a solve (derived), stores it, and the u equals
    quadprog."""
    prob, a, b, lx, lu = _problem(N=10)
    db = ExperienceDatabase()
    db.set_problem(prob)
    x = np.array([0.0, 0.0])
    derived = 0
    for t in range(40):
        h, gamma = _vectors(prob, a, lx, lu, x, 30.0)
        last = db.get(db.last_hit)
        n_before = len(db)
        q = db.query(h, gamma, now=float(t))
        u_ref = qp_reference(prob.H, h, prob.Gamma, gamma)
        if q.hit:
            assert_u_close(q.u, u_ref, f"t={t}")
            if q.derived:
                derived += 1
                shifts = {tuple(int(i) for i in prob.shift_rows(last.active, kt))
                          for kt in (True, False)}
                assert db.get(q.entry_id).active in shifts
                assert len(db) == n_before + 1
        else:
            db.add(_active(prob, h, gamma), float(t))
        x = a @ x + b[:, 0] * u_ref[0]
    assert derived >= 1, "the time-shifted set was never used"


def test_find_optimal_is_the_query_without_its_effects():
    """The look-ahead search (``find_optimal``) names what ``query`` would apply (a stored
    entry, or the derived set it would store, or nothing) and leaves the table, importances,
    hit counts and the last hit untouched."""
    prob, a, b, lx, lu = _problem(N=10)
    db = ExperienceDatabase()
    db.set_problem(prob)
    x = np.array([0.0, 0.0])
    seen = {"entry": 0, "derived": 0, "miss": 0}
    for t in range(40):
        h, gamma = _vectors(prob, a, lx, lu, x, 30.0)
        before = (db.to_dict(), db.last_hit, db.changes)
        eid, derived = db.find_optimal(h, gamma)
        assert (db.to_dict(), db.last_hit, db.changes) == before
        q = db.query(h, gamma, now=float(t))
        if eid >= 0:
            seen["entry"] += 1
            assert q.hit and not q.derived and q.entry_id == eid
        elif derived is not None:
            seen["derived"] += 1
            assert q.hit and q.derived and db.get(q.entry_id).active == derived
        else:
            seen["miss"] += 1
            assert not q.hit
            db.add(_active(prob, h, gamma), float(t))
        u_ref = qp_reference(prob.H, h, prob.Gamma, gamma)
        x = a @ x + b[:, 0] * u_ref[0]
    assert min(seen.values()) >= 1, seen


# ---------------------------------------------------------------- the database file
def _flown_controller(steps=80, **kw):
    s = quad_settings(**kw)
    ctrl = RobustEPC(quad_model(), s)
    a, b = double_integrator_ab(s.dt_s, 3)
    e = np.array([0, 0, 0.5 * G_M_S2 * s.dt_s**2, 0, 0, G_M_S2 * s.dt_s])
    x = np.zeros(6)
    for t in range(steps):
        target = [3.0, -2.0, 1.0] if t < steps // 2 else [0.0, 0.0, 0.0]
        res = ctrl.step(Estimate(x, 1e-5 * np.eye(6)), np.tile([*target, 0, 0, 0], (25, 1)))
        x = a @ x + b @ res.u_applied + e
    return s, ctrl, x


@pytest.fixture(scope="module")
def flown():
    return _flown_controller()


def test_file_round_trip(tmp_path, flown):
    s, ctrl, _ = flown
    assert len(ctrl.db) >= 3
    path = tmp_path / "db" / "experience.json"
    sig = problem_signature(s)
    save_database(path, ctrl.db, sig)
    assert sorted(os.listdir(path.parent)) == ["experience.json"]      # no temp files
    db2 = ExperienceDatabase(capacity=s.capacity)
    assert load_database(path, db2, sig) == len(ctrl.db)
    assert db2.to_dict() == ctrl.db.to_dict()
    # The loaded entries still reproduce the controller's hits on the same problem.
    db2.set_problem(ctrl.db._prob)
    for e in ctrl.db.entries():
        assert db2.find(e.active) == e.id


class _CountingGate:
    def __init__(self):
        self.waits = 0

    def wait(self):
        self.waits += 1


@pytest.mark.parametrize("n", [0, 1, 31, 32, 33, 100])
def test_encoded_in_chunks_is_the_single_json_dumps(n):
    """The saver encodes ENCODE_CHUNK entries per call (the loop's thread gets the interpreter
    between them): the bytes are exactly one json.dumps of the payload, a gate wait per chunk."""
    rng = np.random.default_rng(n)
    db = ExperienceDatabase(capacity=200)
    for k in range(n):
        extra = rng.choice(np.arange(100, 300), size=int(rng.integers(0, 12)), replace=False)
        eid, _ = db.add((k, *extra.tolist()), now=float(k))     # distinct sets: n entries
        db.get(eid).importance = float(rng.integers(0, 5))     # ties: order must match too
        db.get(eid).hits = int(rng.integers(0, 9))
    assert len(db) == n
    sig = {"n": 6, "horizon": 25, "constraint_rows_sha256": "ab" * 32}
    ref = json.dumps({"format": persistence.FORMAT, "version": persistence.VERSION,
                      "signature": sig, "database": db.to_dict()}, separators=(",", ":"))
    gate = _CountingGate()
    snap = db.snapshot()
    assert snap.to_dict() == db.to_dict()
    assert persistence.encode_database(snap.to_dict(), sig, gate) == ref.encode()
    assert gate.waits == -(-n // persistence.ENCODE_CHUNK)


def test_a_snapshot_does_not_follow_the_table(tmp_path):
    db = ExperienceDatabase(capacity=2)
    db.add((1, 2), now=0.0)
    snap, kept = db.snapshot(), db.to_dict()
    db.get(0).hits = 5
    db.add((3,), now=1.0)
    db.add((4,), now=2.0)                                  # evicts (1, 2)
    assert snap.to_dict() == kept
    with pytest.raises(dataclasses.FrozenInstanceError):
        snap.next_id = 9
    path, sig = tmp_path / "db.json", {"horizon": 1, "state_rows": 4, "input_rows": 2}
    save_database(path, snap, sig)
    back = ExperienceDatabase(capacity=2)
    assert load_database(path, back, sig) == 1 and back.to_dict() == kept


@pytest.mark.parametrize("change,key", [
    (dict(horizon=20, intermediate_horizon=10), "horizon"),
    (dict(vmax=1.5), None),                           # limits only: same rows, same meaning
    ("rows", "constraint_rows_sha256"),
    ("count", "state_rows"),
])
def test_file_signature_mismatch_is_refused_and_kept(tmp_path, flown, change, key):
    s, ctrl, _ = flown
    path = tmp_path / "experience.json"
    save_database(path, ctrl.db, problem_signature(s))
    before = path.read_bytes()
    mtime = path.stat().st_mtime_ns
    if change == "rows":
        G = s.state_constraints.G.copy()
        G[0, 3] = 2.0                                       # 2 v_n <= 1: another half-plane
        s2 = dataclasses.replace(s, state_constraints=type(s.state_constraints)(
            G, s.state_constraints.g))
    elif change == "count":
        from repc_companion.control.constraints import Polytope
        s2 = dataclasses.replace(s, state_constraints=Polytope.box(6, {3: (-1, 1), 4: (-1, 1)}))
    else:
        s2 = quad_settings(**change)
    db2 = ExperienceDatabase()
    if key is None:
        assert load_database(path, db2, problem_signature(s2)) == len(ctrl.db)
        return
    with pytest.raises(DatabaseFileError) as exc:
        load_database(path, db2, problem_signature(s2))
    assert key in str(exc.value) and str(path) in str(exc.value)
    assert len(db2) == 0
    assert path.read_bytes() == before and path.stat().st_mtime_ns == mtime


def _payload(sig, entries, **top):
    d = {"format": "repc-experience-db", "version": 1, "signature": sig,
         "database": {"next_id": 10, "entries": entries}}
    d.update(top)
    return json.dumps(d)


@pytest.mark.parametrize("content", [
    b"\x00\xff garbage",
    b'{"format": "repc-experience-db", "version": 1, "signa',
    b"[1, 2, 3]",
    "WRONGFORMAT",
    "VERSION2",
    "OUTOFRANGE",
    "NEGATIVE",
    "DUPROW",
    "NOTLIST",
    "NOIMPORTANCE",
    "NANIMPORTANCE",
    "NOID",
])
def test_corrupt_files_are_refused(tmp_path, content):
    s = quad_settings()
    sig = problem_signature(s)
    rows = s.horizon * (s.state_constraints.rows + s.input_constraints.rows)
    good = {"id": 0, "active": [1, 2], "importance": 1.0, "created": 1.0, "hits": 0}
    text = {
        "WRONGFORMAT": _payload(sig, [good], format="other"),
        "VERSION2": _payload(sig, [good], version=2),
        "OUTOFRANGE": _payload(sig, [dict(good, active=[rows])]),
        "NEGATIVE": _payload(sig, [dict(good, active=[-1])]),
        "DUPROW": _payload(sig, [dict(good, active=[3, 3])]),
        "NOTLIST": _payload(sig, [dict(good, active=5)]),
        "NOIMPORTANCE": _payload(sig, [{"id": 0, "active": [1], "created": 0.0}]),
        "NANIMPORTANCE": _payload(sig, [good, dict(good, id=1, active=[5],
                                                   importance=float("nan"))]),
        "NOID": _payload(sig, [good, {"active": [5], "importance": 1.0, "created": 1.0}]),
    }.get(content) if isinstance(content, str) else None
    path = tmp_path / "experience.json"
    path.write_bytes(text.encode() if text is not None else content)
    before = path.read_bytes()
    db = ExperienceDatabase()
    db.add((4, 7), 3.0)                                  # what was there before the load
    kept = db.to_dict()
    with pytest.raises(DatabaseFileError):
        load_database(path, db, sig)
    assert path.read_bytes() == before
    assert db.to_dict() == kept and len(db) == 1, "a refused file changed the table"


@pytest.mark.parametrize("dup", ["active", "id"])
def test_file_with_duplicate_entries_is_refused(tmp_path, dup):
    """Two entries with the same active set (or the same id) are a corrupt file: accepting it
    leaves the table inconsistent (len() counts 2, one set; clear() then raises KeyError)."""
    s = quad_settings()
    sig = problem_signature(s)
    e1 = {"id": 0, "active": [1], "importance": 1.0, "created": 1.0}
    e2 = dict(e1, id=1, importance=2.0) if dup == "active" else dict(e1, active=[2])
    path = tmp_path / "experience.json"
    path.write_text(_payload(sig, [e1, e2]))
    db = ExperienceDatabase()
    try:
        load_database(path, db, sig)
    except DatabaseFileError:
        return
    # Accepted: then it must at least be a consistent table.
    assert len(db) == len({e.active for e in db.entries()}) == len({e.id for e in db.entries()})
    db.clear()
    raise AssertionError("duplicate entries were accepted")


def test_load_missing_file_raises_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_database(tmp_path / "nope.json", ExperienceDatabase(), problem_signature(
            quad_settings()))


def test_save_is_atomic_when_the_rename_fails(tmp_path, flown, monkeypatch):
    s, ctrl, _ = flown
    sig = problem_signature(s)
    path = tmp_path / "experience.json"
    save_database(path, ExperienceDatabase(), sig)          # the old (empty) database
    old = path.read_bytes()

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        save_database(path, ctrl.db, sig)
    assert path.read_bytes() == old
    assert sorted(os.listdir(tmp_path)) == ["experience.json"]   # temp file removed
    monkeypatch.undo()
    save_database(path, ctrl.db, sig)
    db2 = ExperienceDatabase()
    assert load_database(path, db2, sig) == len(ctrl.db)


def test_save_is_atomic_when_the_write_fails(tmp_path, flown, monkeypatch):
    s, ctrl, _ = flown
    sig = problem_signature(s)
    path = tmp_path / "experience.json"
    save_database(path, ctrl.db, sig)
    old = path.read_bytes()

    def boom(fd):
        raise OSError("fsync failed")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError):
        save_database(path, ExperienceDatabase(), sig)
    assert path.read_bytes() == old
    assert sorted(os.listdir(tmp_path)) == ["experience.json"]


def test_reloaded_database_keeps_lru_semantics_after_restart(tmp_path):
    """M_prior: a controller restarted with a saved database. An entry that hits after the
    restart is the most recently used one and must not be the next eviction victim."""
    s, ctrl, x = _flown_controller(steps=120)
    path = tmp_path / "experience.json"
    sig = problem_signature(s)
    save_database(path, ctrl.db, sig)
    db = ExperienceDatabase(capacity=len(ctrl.db))          # full after loading
    load_database(path, db, sig)
    ctrl2 = RobustEPC(quad_model(), s, database=db)
    res = ctrl2.step(Estimate(x, 1e-5 * np.eye(6)), np.tile([0.0] * 6, (25, 1)))
    assert res.hit, ctrl2.stats
    top = db.entries()[0]
    assert top.id == res.controller_index, (
        f"hit entry {res.controller_index} has importance {db.get(res.controller_index).importance}"
        f" < {top.importance} of entry {top.id} (last used before the restart)")
    victim = min(db.entries(), key=lambda e: e.importance)
    assert victim.id != res.controller_index
