import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from repc_companion.telemetry import schema
from repc_companion.telemetry.keys import vehicle_keys
from repc_companion.telemetry.publisher import build_zenoh_config
from repc_companion.telemetry.settings import TelemetrySettings, zenoh_config_fragments

NAN = math.nan


def test_keys():
    k = vehicle_keys("quad-1")
    assert (k.state, k.control, k.tube, k.db, k.events) == (
        "repc/quad-1/state", "repc/quad-1/control", "repc/quad-1/tube", "repc/quad-1/db",
        "repc/quad-1/events")
    assert k.db_snapshot == "repc/quad-1/db/snapshot" and k.alive == "repc/quad-1/alive"
    assert k.channel("truth") == "repc/quad-1/truth" and k.all_publications == "repc/quad-1/**"
    for bad in ("", "a/b", "a*", "x$", "a b", None):
        with pytest.raises(ValueError):
            vehicle_keys(bad)
    with pytest.raises(ValueError):
        k.channel("nope")


def test_state_message_nan_to_null_and_copy():
    pos = np.array([1.0, NAN, 3.0])
    d = schema.state_message(1.5, pos_ned_m=pos, vel_ned_m_s=[0, 0, np.inf],
                             cov_diag=np.full(6, 0.1), vo_quality_pct=-1, q_wxyz=[1, 0, 0, 0],
                             time_usec=np.uint64(7), age_s=NAN)
    pos[0] = 99.0  # the builder copied
    raw = schema.to_json_bytes(d)
    back = json.loads(raw)  # strict JSON: NaN would be invalid
    assert b"NaN" not in raw and b"Infinity" not in raw
    assert back["schema"] == "repc.v1" and back["type"] == "state" and back["t_s"] == 1.5
    assert back["pos_ned_m"] == [1.0, None, 3.0] and back["vel_ned_m_s"] == [0, 0, None]
    assert back["age_s"] is None and back["time_usec"] == 7 and back["vo_quality_pct"] == -1
    assert schema.parse(raw) == back


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="cov_diag"):
        schema.state_message(0, pos_ned_m=[0, 0, 0], vel_ned_m_s=[0, 0, 0], cov_diag=[1, 2],
                             vo_quality_pct=1)
    with pytest.raises(ValueError):
        schema.tube_message(0, delta_x=[1, 2], delta_u=[[1, 2, 3]])
    with pytest.raises(ValueError):
        schema.event_message(0, kind="x", message="y", severity="loud")
    with pytest.raises(ValueError):
        schema.parse(b'{"schema":"other"}')


def test_control_tube_db_event_payloads():
    c = schema.control_message(2.0, u_ned_m_s2=[0, 0, -9.81], controller_index=-1, hit=False,
                               query_us=12.5, cycle_us=NAN, mode="offboard",
                               q_wxyz_cmd=[1, 0, 0, 0], thrust_norm=0.5)
    assert c["controller_index"] == -1 and c["cycle_us"] is None and c["type"] == "control"
    t = schema.tube_message(2.0, delta_x=np.ones((26, 6)), delta_u=np.zeros((25, 3)), alpha=0.05)
    assert (t["n"], t["m"], t["horizon"]) == (6, 3, 25) and len(t["delta_x"]) == 26
    e = schema.db_entry(0, np.array([1, 5]), 3.0, 7, 0.5)
    db = schema.db_message(2.0, revision=4, capacity=200, entries=[e],
                           layout={"n": 6, "m": 3, "N": 25})
    assert db["size"] == 1 and db["entries"][0]["active_set"] == [1, 5]
    snap = schema.db_message(2.0, revision=4, capacity=200, entries=[e], kind="db_snapshot")
    assert snap["type"] == "db_snapshot"
    ev = schema.event_message(3.0, kind="failsafe", message="stale odometry",
                              severity="critical", data={"age_s": np.float64(0.3), "x": NAN})
    assert json.loads(schema.to_json_bytes(ev))["data"] == {"age_s": 0.3, "x": None}
    for p in (c, t, db, ev):
        assert schema.parse(schema.to_json_bytes(p))["t_s"] == p["t_s"]


_ROW = st.tuples(st.integers(0, 2**40), st.lists(st.integers(0, 10**4), max_size=40),
                st.floats(allow_nan=True, allow_infinity=True), st.integers(0, 2**40),
                st.floats(allow_nan=True, allow_infinity=True))


@given(st.lists(_ROW, max_size=20))
def test_db_entries_equals_db_entry_per_row(rows):
    """The loop's bulk builder gives exactly db_entry's dicts, non-finite numbers as None."""
    fast = schema.db_entries(rows)
    assert fast == [schema.db_entry(*r) for r in rows]
    assert json.loads(schema.to_json_bytes({"e": fast}))["e"] == fast


def test_db_message_takes_the_entries_as_built():
    entries = schema.db_entries([(3, (1, 2), 5.0, 2, 0.25), (4, (7,), math.inf, 0, 1.0)])
    db = schema.db_message(1.0, revision=2, capacity=10, entries=entries)
    snap = schema.db_message(1.0, revision=2, capacity=10, entries=entries, kind="db_snapshot")
    assert db["entries"] == snap["entries"] == entries and db["size"] == 2
    assert db["entries"] is not entries                    # the caller's list stays its own
    assert db["entries"][1]["importance"] is None


def test_settings_fragments_and_validation():
    tls = ("transport/link/tls/root_ca_certificate", '"/tmp/ca.pem"')
    s = TelemetrySettings(vehicle_id="v", json5_overrides=(tls,))
    frags = dict(zenoh_config_fragments(s))
    assert frags["mode"] == '"peer"' and frags["scouting/multicast/enabled"] == "false"
    assert json.loads(frags["listen/endpoints"]) == ["tcp/127.0.0.1:7447"]
    assert frags["transport/link/tls/root_ca_certificate"] == '"/tmp/ca.pem"'
    # a connect endpoint is retried every 0.1-1 s, not Zenoh's default backoff to 4 s
    assert "period_max_ms: 1000" in frags["connect/retry"]
    assert build_zenoh_config(s) is not None                 # zenoh accepts every fragment
    with pytest.raises(ValueError):
        TelemetrySettings(mode="mesh")
    for bad in (0, -1, 2.5, "many", True):
        with pytest.raises(ValueError, match=rf"telemetry.events_history .*got {bad!r}"):
            TelemetrySettings(events_history=bad)
    with pytest.raises(ValueError):
        TelemetrySettings(vehicle_id="a/b")


def test_to_json_bytes_equals_the_json_module_and_refuses_what_has_no_json_form():
    a = np.arange(12.0).reshape(3, 4)
    payload = {"v": a[:, ::2], "m": a, "n": np.float32(0.5), "i": np.int64(-3), "b": np.bool_(1),
               "t": (1, 2.5), "nan": [NAN, np.inf], "big": 2 ** 70, 3: "int key"}
    back = json.loads(schema.to_json_bytes(payload))
    assert back == json.loads(json.dumps(schema.jsonable(payload)))
    assert back["v"] == [[0.0, 2.0], [4.0, 6.0], [8.0, 10.0]] and back["nan"] == [None, None]
    assert back["big"] == 2 ** 70 and back["3"] == "int key"
    with pytest.raises(TypeError, match="object"):
        schema.to_json_bytes({"x": object()})
