"""Schema ``repc.v1``: JSON payloads of the telemetry channels (pure builders).

Every payload is a JSON object with ``"schema": "repc.v1"``, ``"type"`` (the channel) and
``"t_s"`` (seconds on the daemon's clock: monotonic in flight, simulated time in lockstep
SITL). Arrays are nested lists; NaN and +-inf become ``null``. Field reference:
``docs/telemetry.md``.

The builders run in the control loop, so they only validate shapes and take read-only
float64 copies of the arrays (the caller may reuse its buffers): a few microseconds. The
conversion to JSON (lists, NaN -> null) happens in :func:`to_json_bytes`, which the
publisher and the flight log call on their background threads.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import orjson

SCHEMA = "repc.v1"
SEVERITIES = ("debug", "info", "warning", "error", "critical")


def jsonable(obj):
    """Recursively convert numpy arrays/scalars, tuples, mappings to JSON-safe Python values,
    with non-finite floats as None."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f":
            if np.all(np.isfinite(obj)):
                return obj.tolist()
            return jsonable(obj.astype(object))
        if obj.dtype.kind == "O":
            return [jsonable(v) for v in obj]
        return obj.tolist()
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    raise TypeError(f"cannot encode {type(obj).__name__} as repc.v1 JSON")


def _default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} as repc.v1 JSON")


_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def to_json_bytes(payload: Mapping) -> bytes:
    """Compact UTF-8 JSON; NaN/inf anywhere become null (never invalid JSON).

    orjson encodes float64 arrays and non-finite floats (as null) itself, ~10x faster than
    the json module: the telemetry and flight-log threads run this for every message.

    Raises TypeError for objects that have no JSON form.
    """
    try:
        return orjson.dumps(payload, default=_default, option=_ORJSON_OPTIONS)
    except orjson.JSONEncodeError:
        # what orjson refuses (an integer beyond 64 bits, a non-string key, an object with no
        # JSON form): the json module on the sanitized payload (TypeError for the last)
        return json.dumps(jsonable(payload), separators=(",", ":"), allow_nan=False).encode()


def parse(data: bytes | str) -> dict:
    """Decode a repc.v1 payload; raises ValueError if it is not one."""
    obj = json.loads(data)
    if not isinstance(obj, dict) or obj.get("schema") != SCHEMA:
        raise ValueError("not a repc.v1 payload")
    return obj


def _vec(x, shape: tuple[int, ...], name: str):
    if x is None:
        return None
    a = np.array(x, dtype=np.float64)  # a copy: the caller may reuse its buffer
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")
    a.flags.writeable = False
    return a


def _mat(x, ncols: int, name: str):
    a = np.array(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != ncols:
        raise ValueError(f"{name}: expected shape (k, {ncols}), got {a.shape}")
    a.flags.writeable = False
    return a


def _num(x) -> float | None:
    f = float(x)
    return f if math.isfinite(f) else None


def _head(kind: str, t_s: float) -> dict:
    return {"schema": SCHEMA, "type": kind, "t_s": _num(t_s)}


def state_message(
    t_s: float,
    *,
    pos_ned_m,
    vel_ned_m_s,
    cov_diag,
    vo_quality_pct: int,
    time_usec: int | None = None,
    q_wxyz=None,
    cov_source: str = "",
    age_s: float | None = None,
    reset_counter: int | None = None,
    meas_noise_diag=None,
    meas_noise_source: str = "",
) -> dict:
    """``state``: the estimate the controller used.

    Parameters
    ----------
    pos_ned_m, vel_ned_m_s : (3,)
    cov_diag : (6,)
        Variances of (x, y, z, vx, vy, vz) (m^2, m^2/s^2); NaN -> null when unknown.
    vo_quality_pct : int
        -1 unknown, 0..100.
    q_wxyz : (4,) or None
    cov_source : str
        Where the covariance came from ("covariance", "quality", "worst", ...).
    meas_noise_diag : (6,) or None
        Diagonal of the measurement noise V the belief propagation used (m^2, m^2/s^2).
    meas_noise_source : str
        Where V came from: "vo" (the position source's own report) or "autopilot".
    """
    d = _head("state", t_s)
    d.update(
        time_usec=None if time_usec is None else int(time_usec),
        pos_ned_m=_vec(pos_ned_m, (3,), "pos_ned_m"),
        vel_ned_m_s=_vec(vel_ned_m_s, (3,), "vel_ned_m_s"),
        q_wxyz=_vec(q_wxyz, (4,), "q_wxyz"),
        cov_diag=_vec(cov_diag, (6,), "cov_diag"),
        cov_source=str(cov_source),
        vo_quality_pct=int(vo_quality_pct),
        age_s=None if age_s is None else _num(age_s),
        reset_counter=None if reset_counter is None else int(reset_counter),
        meas_noise_diag=_vec(meas_noise_diag, (6,), "meas_noise_diag"),
        meas_noise_source=str(meas_noise_source),
    )
    return d


def control_message(
    t_s: float,
    *,
    u_ned_m_s2,
    controller_index: int,
    hit: bool,
    query_us: float,
    cycle_us: float,
    mode: str,
    setpoint_pos_ned_m=None,
    setpoint_vel_ned_m_s=None,
    q_wxyz_cmd=None,
    thrust_norm: float | None = None,
    status: str = "",
) -> dict:
    """``control``: the applied input of one cycle.

    Parameters
    ----------
    u_ned_m_s2 : (3,)
        Applied thrust-acceleration vector (NED).
    controller_index : int
        Database entry used, -1 for the intermediate controller.
    hit : bool
        Database hit (an entry was optimal).
    query_us, cycle_us : float
        Database query time and whole control-cycle time, microseconds.
    mode : str
        Supervisor mode (e.g. "offboard", "hold").
    setpoint_pos_ned_m, setpoint_vel_ned_m_s : (3,) or None
    q_wxyz_cmd : (4,) or None
        Attitude sent in SET_ATTITUDE_TARGET.
    thrust_norm : float or None
        Normalized thrust sent (0..1).
    """
    d = _head("control", t_s)
    d.update(
        u_ned_m_s2=_vec(u_ned_m_s2, (3,), "u_ned_m_s2"),
        setpoint_pos_ned_m=_vec(setpoint_pos_ned_m, (3,), "setpoint_pos_ned_m"),
        setpoint_vel_ned_m_s=_vec(setpoint_vel_ned_m_s, (3,), "setpoint_vel_ned_m_s"),
        q_wxyz_cmd=_vec(q_wxyz_cmd, (4,), "q_wxyz_cmd"),
        thrust_norm=None if thrust_norm is None else _num(thrust_norm),
        controller_index=int(controller_index),
        hit=bool(hit),
        query_us=_num(query_us),
        cycle_us=_num(cycle_us),
        mode=str(mode),
        status=str(status),
    )
    return d


def tube_message(t_s: float, *, delta_x, delta_u, alpha: float | None = None) -> dict:
    """``tube``: constraint-tightening bounds over the horizon.

    Parameters
    ----------
    delta_x : (N + 1, n) or (N, n)
        State bounds delta^x_k (eq. 7), units of the state.
    delta_u : (N, m)
        Input bounds delta^u_k (eq. 8), m/s^2.
    alpha : float or None
        Risk level of the chance constraints.
    """
    dx = np.asarray(delta_x, dtype=np.float64)
    du = np.asarray(delta_u, dtype=np.float64)
    if dx.ndim != 2 or du.ndim != 2:
        raise ValueError(f"delta_x, delta_u must be 2-D, got {dx.shape}, {du.shape}")
    d = _head("tube", t_s)
    d.update(
        n=int(dx.shape[1]), m=int(du.shape[1]), horizon=int(du.shape[0]),
        delta_x=_mat(dx, dx.shape[1], "delta_x"),
        delta_u=_mat(du, du.shape[1], "delta_u"),
        alpha=None if alpha is None else _num(alpha),
    )
    return d


def db_entry(index: int, active_set: Sequence[int], importance: float, hits: int,
             created_s: float) -> dict:
    """One experience-database entry: active set (rows of Gamma), importance, hit count,
    creation time (daemon clock, s); numpy numbers taken too."""
    return db_entries([(int(index), [int(i) for i in active_set], float(importance),
                        int(hits), float(created_s))])[0]


def db_entries(rows: Iterable[tuple[int, Sequence[int], float, int, float]]) -> list[dict]:
    """The entries of a ``db`` message, in the control loop when the table changes: ``rows``
    are (index, active_set, importance, hits, created_s) of Python numbers, as the database
    holds them (:func:`db_entry` converts numpy ones); non-finite numbers become None
    (``x - x == 0.0`` holds exactly for finite floats). No per-field conversion calls: 20
    times faster than converting each entry."""
    return [{"index": i, "active_set": list(a), "importance": imp if imp - imp == 0.0 else None,
             "hits": h, "created_s": c if c - c == 0.0 else None}
            for i, a, imp, h, c in rows]


def db_message(t_s: float, *, revision: int, capacity: int, entries: Sequence[Mapping],
               layout: Mapping | None = None, kind: str = "db") -> dict:
    """``db`` (on change) and the ``db/snapshot`` reply (``kind="db_snapshot"``).

    ``revision`` increases whenever the table changes; the publisher sends ``db`` only when
    it differs from the last one sent. ``entries`` are :func:`db_entry` (or
    :func:`db_entries`) dicts, taken as they are: the list may be shared by both kinds.
    ``layout`` describes the problem (n, m, N, constraint rows) like the persistence
    signature.
    """
    if kind not in ("db", "db_snapshot"):
        raise ValueError(f"kind must be 'db' or 'db_snapshot', got {kind!r}")
    d = _head(kind, t_s)
    d.update(
        revision=int(revision),
        capacity=int(capacity),
        size=len(entries),
        layout=jsonable(dict(layout)) if layout is not None else None,
        entries=list(entries),
    )
    return d


def db_messages(t_s: float, *, revision: int, capacity: int,
                rows: Iterable[tuple[int, Sequence[int], float, int, float]],
                layout: Mapping | None = None) -> tuple[dict, dict]:
    """The ``db`` message and the ``db/snapshot`` reply from one pass over ``rows`` (as for
    :func:`db_entries`, in the order to publish), sharing one entry list."""
    entries = db_entries(rows)
    return tuple(db_message(t_s, revision=revision, capacity=capacity, entries=entries,
                            layout=layout, kind=k) for k in ("db", "db_snapshot"))


def event_message(t_s: float, *, kind: str, message: str, severity: str = "info",
                  data: Mapping | None = None) -> dict:
    """``events``: mode changes, failsafes, warnings.

    ``kind`` is a short machine-readable tag ("mode_change", "failsafe", "telemetry_down",
    ...), ``severity`` one of :data:`SEVERITIES`, ``data`` any JSON-able details.
    """
    if severity not in SEVERITIES:
        raise ValueError(f"severity must be one of {SEVERITIES}, got {severity!r}")
    d = _head("event", t_s)
    d.update(kind=str(kind), severity=severity, message=str(message),
             data=jsonable(dict(data)) if data is not None else {})
    return d


def events_recent_message(events: Sequence[Mapping]) -> dict:
    """The ``events/recent`` reply: the last events (:func:`event_message` dicts, oldest
    first). ``t_s`` is the newest event's (None when there is none yet)."""
    events = list(events)
    d = _head("events_recent", 0.0)
    d.update(t_s=events[-1]["t_s"] if events else None)
    d.update(size=len(events), events=events)
    return d
