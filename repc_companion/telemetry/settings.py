"""Telemetry settings and the Zenoh configuration built from them (pure; no zenoh import).

The service's config maps its YAML onto :class:`TelemetrySettings`. Anything beyond the
common knobs (TLS, access control, timeouts...) is passed through verbatim as
``(config path, raw json5)`` pairs in ``json5_overrides``, e.g.
``("transport/link/tls/root_ca_certificate", '"/etc/repc/ca.pem"')`` or
``("access_control", '{"enabled": true, ...}')``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from .keys import vehicle_keys

MODES = ("peer", "client", "router")
CLOSE_TIMEOUT_MAX_S = 10.0   # close() runs at shutdown, within the unit's TimeoutStopSec (15 s)
CONNECT_RETRY = "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"


@dataclass(frozen=True, slots=True)
class TelemetrySettings:
    """What the publisher needs. Defaults: peer mode listening on loopback, no scouting.

    Attributes
    ----------
    vehicle_id : str
        Key prefix ``repc/<vehicle_id>/``.
    enabled : bool
        False: the publisher is a counting no-op (no session).
    mode : str
        Zenoh mode, "peer" (default), "client" (needs a router) or "router".
    listen_endpoints, connect_endpoints : tuple of str
        Zenoh locators, e.g. ``"tcp/127.0.0.1:7447"``.
    multicast_scouting : bool
        Zenoh multicast discovery (off by default: explicit endpoints only).
    json5_overrides : tuple of (str, str)
        Raw json5 fragments inserted last (TLS, ACL, ...); see :func:`json5_pairs` for what
        is accepted (normalized to pairs of strings).
    queue_size : int
        Bound of the publish queue (oldest dropped first).
    events_history : int
        Events kept for the ``events/recent`` queryable (a monitor that joins late, or
        reconnects, catches up on what it missed; oldest dropped first).
    tube_max_hz : float
        Rate limit of ``tube`` (0 = unlimited).
    express : bool
        Zenoh express (no batching: lower latency).
    close_timeout_s : float
        Bound on ``close()``, at most ``CLOSE_TIMEOUT_MAX_S``.
    """

    vehicle_id: str = "vehicle1"
    enabled: bool = True
    mode: str = "peer"
    listen_endpoints: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect_endpoints: tuple[str, ...] = ()
    multicast_scouting: bool = False
    json5_overrides: tuple[tuple[str, str], ...] = ()
    queue_size: int = 512
    events_history: int = 256
    tube_max_hz: float = 10.0
    express: bool = True
    close_timeout_s: float = 2.0

    def __post_init__(self):
        vehicle_keys(self.vehicle_id)
        if self.mode not in MODES:
            raise ValueError(f"telemetry mode must be one of {MODES}, got {self.mode!r}")
        for name in ("queue_size", "events_history"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"telemetry.{name} must be an integer >= 1, got {v!r}")
        for name in ("listen_endpoints", "connect_endpoints"):
            v = getattr(self, name)
            if not isinstance(v, (tuple, list)) or not all(isinstance(e, str) and e
                                                           for e in v):
                raise ValueError(f"telemetry.{name} must be a list of endpoint strings "
                                 f"(e.g. [tcp/127.0.0.1:7447]), got {v!r}")
        for name in ("enabled", "multicast_scouting", "express"):
            v = getattr(self, name)
            if not isinstance(v, bool):
                raise ValueError(f"telemetry.{name} must be true or false, got {v!r}")
        for name, lo, hi, what in (("tube_max_hz", 0.0, math.inf, ">= 0 (0: no limit)"),
                                   ("close_timeout_s", 0.0, CLOSE_TIMEOUT_MAX_S,
                                    f"in (0, {CLOSE_TIMEOUT_MAX_S:g}]")):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or not (lo <= v <= hi) or (name == "close_timeout_s" and v == 0):
                raise ValueError(f"telemetry.{name} must be a number {what}, got {v!r}")
        object.__setattr__(self, "json5_overrides", json5_pairs(self.json5_overrides))


def json5_pairs(overrides) -> tuple[tuple[str, str], ...]:
    """``json5_overrides`` as (config path, json5 text) pairs: a list of pairs or a mapping
    path -> value; a value that is a string is raw json5 (``'"/etc/repc/ca.pem"'``), any other
    (true, 3, a list, a mapping, as YAML writes them) is encoded as JSON. ValueError names the
    bad entry."""
    items = overrides.items() if isinstance(overrides, dict) else overrides
    if isinstance(items, (str, bytes)):
        raise ValueError(f"telemetry.json5_overrides must be a list of [path, json5] pairs or "
                         f"a mapping, got {overrides!r}")
    out = []
    for item in items:
        if not isinstance(item, (tuple, list)) or len(item) != 2 or \
                not isinstance(item[0], str) or not item[0]:
            raise ValueError(f"telemetry.json5_overrides: each entry must be a [config path, "
                             f"json5] pair, got {item!r}")
        path, value = item
        if not isinstance(value, str):
            try:
                value = json.dumps(value, allow_nan=False)
            except (TypeError, ValueError):
                raise ValueError(f"telemetry.json5_overrides: {path}: cannot be written as "
                                 f"json5, got {value!r}") from None
        out.append((path, value))
    return tuple(out)


def zenoh_config_fragments(s: TelemetrySettings) -> list[tuple[str, str]]:
    """The ``(path, json5)`` pairs inserted into ``zenoh.Config`` in order."""
    frags = [
        ("mode", json.dumps(s.mode)),
        ("scouting/multicast/enabled", json.dumps(bool(s.multicast_scouting))),
        ("listen/endpoints", json.dumps(list(s.listen_endpoints))),
        ("connect/endpoints", json.dumps(list(s.connect_endpoints))),
        # Zenoh's default retry backs off to 4 s: a monitor started before the daemon (or a
        # daemon whose router restarted) would miss up to 4 s of telemetry. Retry a
        # connect endpoint every 0.1 s, backing off to 1 s (a json5 override still wins).
        ("connect/retry", CONNECT_RETRY),
    ]
    frags.extend(s.json5_overrides)
    return frags
