"""`loop.start: on_arm`: a daemon started at boot commands nothing until the pilot arms, and
never takes over a vehicle that was armed before it came up."""

from __future__ import annotations

import time

from ._daemon import Daemon
from ._fake_px4 import FakePX4

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400


def _commands_nothing(d: Daemon, ap: FakePX4) -> None:
    """Wait until the daemon is up and has read its parameters (its PARAM_REQUEST_READ;
    start-up takes seconds on a loaded machine), then autopilot and state present for 2 s:
    no mode request, no arming, no setpoints."""
    assert ap.wait(lambda: ap.of_type("PARAM_REQUEST_READ") or not d.alive(), 60.0)
    time.sleep(2.0)
    assert d.alive(), d.output()[-2000:]
    assert not ap.commands(MAV_CMD_DO_SET_MODE)
    assert not ap.commands(MAV_CMD_COMPONENT_ARM_DISARM)
    assert not ap.setpoints()


def test_on_arm_gate_waits_for_the_pilot(tmp_path):
    d = Daemon(tmp_path, {"loop": {"start": "on_arm"}})
    ap = FakePX4(d.port).start()
    try:
        d.start()
        _commands_nothing(d, ap)
        # The pilot arms: the daemon streams setpoints, then requests the offboard mode.
        t_arm = time.monotonic()
        ap.armed = True
        req = ap.wait(lambda: ap.commands(MAV_CMD_DO_SET_MODE, since=t_arm), 10.0)
        assert req, d.output()[-2000:]
        assert len(ap.setpoints(since=t_arm)) > 50      # > 1 s of streaming at 100 Hz first
    finally:
        d.stop()
        ap.close()


def test_a_vehicle_armed_before_the_daemon_came_up_is_not_taken_over(tmp_path):
    """A restart in flight (systemd's Restart=on-failure) or a pilot flying by hand: the
    daemon warns and waits for a disarm and a new arming."""
    d = Daemon(tmp_path, {"loop": {"start": "on_arm"}})
    ap = FakePX4(d.port)
    ap.armed = True
    ap.start()
    try:
        d.start()
        _commands_nothing(d, ap)
        ap.armed = False                 # the pilot lands and disarms, then arms again
        time.sleep(0.5)                  # (heartbeats at 10 Hz)
        t_arm = time.monotonic()
        ap.armed = True
        req = ap.wait(lambda: ap.commands(MAV_CMD_DO_SET_MODE, since=t_arm), 10.0)
        assert req, d.output()[-2000:]
    finally:
        d.stop()
        ap.close()
    refused = [e for e in d.events() if e["kind"] == "start_refused_armed"]
    assert len(refused) == 1 and refused[0]["severity"] == "warning"
    assert "not taking control" in refused[0]["message"]


def test_companion_configs_use_the_gate():
    import pathlib

    import yaml

    root = pathlib.Path(__file__).resolve().parents[2] / "configs"
    for name in ("companion_px4.yaml", "companion_ardupilot.yaml"):
        cfg = yaml.safe_load((root / name).read_text())
        assert cfg["loop"]["start"] == "on_arm", name
