"""A daemon killed in flight (SIGKILL: no shutdown, no summary) keeps its flight log up to
about a flush period before the kill and its experience database up to about
``persistence.save_after_change_s`` before it; the restart that systemd makes keeps the log
beside the new one instead of truncating it, and flies with the saved database."""

from __future__ import annotations

import json
import time

from repc_companion.telemetry.mcap_log import LogFile, read_channels

from ._fake_px4 import airborne

FLUSH_S = 1.0      # log.flush_period_s (the default)
SAVE_AFTER_S = 1.0  # persistence.save_after_change_s (the default)


def _saved_sets(state_dir) -> set[tuple[int, ...]]:
    raw = json.loads((state_dir / "experience_db.json").read_text())
    return {tuple(e["active"]) for e in raw["database"]["entries"]}


def test_killed_in_flight_the_log_survives_and_the_restart_keeps_it(tmp_path):
    with airborne(tmp_path, name="flight", settle_s=3.0) as (ap, first):
        t_kill = time.monotonic() - ap.t0        # on the autopilot's clock (ODOMETRY time)
        first.proc.kill()
        first.proc.wait(10)
    assert first.proc.returncode == -9
    log = LogFile(first.log_path)
    assert log.truncated, "a killed daemon cannot have finished its log"
    control = read_channels(first.log_path)["repc/svc1/control"]
    last_t = control[-1]["t_s"]
    print(f"\nkilled at t = {t_kill:.2f} s; the log holds {len(control)} control cycles, "
          f"the last at t = {last_t:.2f} s ({t_kill - last_t:.2f} s lost; "
          f"flush period {FLUSH_S} s)")
    # Everything up to about one flush period (plus the writer's wake-up) before the kill.
    assert last_t > t_kill - 2 * FLUSH_S - 0.5
    assert len(control) > 100 and [m["mode"] for m in control].count("takeoff") > 50
    assert len(ap.setpoints()) >= len([m for m in control if m["mode"] == "takeoff"])

    # The database: every entry the table held well before the kill is on disk.
    db_msgs = read_channels(first.log_path)["repc/svc1/db"]
    before = [m for m in db_msgs if m["t_s"] < t_kill - 2 * SAVE_AFTER_S - 0.5]
    assert before and before[-1]["size"] > 0, "takeoff learned nothing to save"
    learned = {tuple(sorted(e["active_set"])) for e in before[-1]["entries"]}
    saved = _saved_sets(tmp_path / "state")
    print(f"the table held {before[-1]['size']} entries at t = {before[-1]['t_s']:.2f} s, "
          f"{db_msgs[-1]['size']} at t = {db_msgs[-1]['t_s']:.2f} s; {len(saved)} on disk")
    assert learned <= saved

    with airborne(tmp_path, name="flight", settle_s=0.5) as (_ap, second):
        pass                                         # the same log.path, as systemd restarts
    assert second.proc.returncode == 0, second.output()[-2000:]
    earlier = sorted(tmp_path.glob("flight-2*.mcap"))
    assert len(earlier) == 1
    assert read_channels(earlier[0])["repc/svc1/control"] == control   # kept, unchanged
    assert LogFile(earlier[0]).truncated
    assert not LogFile(second.log_path).truncated                       # closed at exit
    ev = second.events()
    rotated = [e for e in ev if e["kind"] == "log_rotated"]
    assert len(rotated) == 1 and str(earlier[0]) in rotated[0]["message"]
    assert ev[0]["kind"] == "startup"
    assert f"loaded {len(saved)} experience entries" in ev[0]["message"]
