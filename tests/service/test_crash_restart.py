"""A daemon killed in flight (SIGKILL: no shutdown, no summary) keeps its flight log up to
about a flush period before the kill, and the restart that systemd makes keeps it beside the
new one instead of truncating it."""

from __future__ import annotations

import time

from repc_companion.telemetry.mcap_log import LogFile, read_channels

from ._daemon import Daemon
from ._fake_px4 import OFFBOARD, FakePX4

FLUSH_S = 1.0      # log.flush_period_s (the default)


def _fly(d: Daemon, seconds: float, *, kill: bool) -> tuple[FakePX4, float]:
    ap = FakePX4(d.port).start()
    try:
        d.start()
        assert ap.wait(lambda: ap.armed and ap.custom_mode == OFFBOARD, 15.0), \
            d.output()[-2000:]
        time.sleep(seconds)
        assert d.alive(), d.output()[-2000:]
        t_end = time.monotonic() - ap.t0        # on the autopilot's clock (ODOMETRY time)
        if kill:
            d.proc.kill()
            d.proc.wait(10)
    finally:
        d.stop()
        ap.close()
    return ap, t_end


def test_killed_in_flight_the_log_survives_and_the_restart_keeps_it(tmp_path):
    first = Daemon(tmp_path, name="flight")
    ap, t_kill = _fly(first, 3.0, kill=True)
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

    second = Daemon(tmp_path, name="flight")       # the same log.path, as systemd restarts it
    _fly(second, 0.5, kill=False)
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
