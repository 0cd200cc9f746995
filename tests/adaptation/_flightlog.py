"""Write a logged flight as the daemon and ``demo --log`` do (state + control per cycle, the
settings as MCAP metadata), for the commands that read flight logs."""

from __future__ import annotations

import json

from repc_companion.telemetry import schema
from repc_companion.telemetry.mcap_log import FlightLog, merge_logs


def write_flight_log(tmp_path, cycles, cfg: dict | None):
    """``cycles``: (t_s, pos (3,), vel (3,), u (3,)[, supervisor mode]) per controller
    cycle (mode "mission" when not given). ``cfg``: the flight's settings (None: a daemon's
    own log, without them). Returns the path."""
    raw = tmp_path / "daemon.mcap"
    with FlightLog(raw, "sitl1") as log:
        for t, pos, vel, u, *mode in cycles:
            log.write("state", schema.state_message(
                t, pos_ned_m=list(pos), vel_ned_m_s=list(vel), cov_diag=[1e-4] * 6,
                vo_quality_pct=100, q_wxyz=[1.0, 0.0, 0.0, 0.0]))
            log.write("control", schema.control_message(
                t, u_ned_m_s2=list(u), controller_index=0, hit=True, query_us=1.0,
                cycle_us=1.0, mode=mode[0] if mode else "mission"))
    if cfg is None:
        return raw
    out = tmp_path / "flight.mcap"
    merge_logs(out, [raw], metadata={"repc.flight": {"config": json.dumps(cfg)}})
    return out
