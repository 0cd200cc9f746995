"""`loop.start: on_arm` in the control cycle (pure): the go is an arming the daemon saw.

A daemon that comes up while the vehicle is armed (systemd restarted it in flight, or a pilot
is flying by hand) must never take it over: it warns once and waits for a disarm and a new
arming. `auto` (the SITL default) starts at once.
"""

from __future__ import annotations

from repc_companion.config import build_settings
from repc_companion.demo.run import demo_config
from repc_companion.link import codec
from repc_companion.link._mav import mavlink
from repc_companion.service.cycle import ControlCycle, CycleInputs
from repc_companion.service.supervisor import State

from .test_takeoff_cycle import _odometry

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
POSCTL = 3 << 16     # PX4 main mode POSCTL
ON_GROUND = (0.0, -1.8, 0.0)   # below the hover mission's start (z = -1 m)


def _heartbeat(armed: bool) -> codec.Heartbeat:
    base = ARMED if armed else mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return codec.heartbeat_from_fields(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                       base, POSCTL, mavlink.MAV_STATE_ACTIVE, 3, 1, 1)


def _cycle(tmp_path, start: str) -> ControlCycle:
    cfg = demo_config("hover", "robust-epc", 14550, 17447, tmp_path, False, "px4",
                      {"loop": {"start": start}, "supervisor": {"param_check": "off"}})
    return ControlCycle(build_settings(cfg))


def _fly(cyc: ControlCycle, armed_per_cycle, t0: int = 0):
    """One cycle per entry (a new heartbeat each, None: no heartbeat); (states, events)."""
    states, events = [], []
    for k, armed in enumerate(armed_per_cycle, start=t0):
        hb = None if armed is None else _heartbeat(armed)
        out = cyc.run(0.01 * k, CycleInputs(odometry=_odometry(k, ON_GROUND), odometry_age_s=0.001,
                                            heartbeat=hb, heartbeat_age_s=0.0))
        cyc.after_send()
        states.append(cyc.state)
        events += [e.kind for e in out.events]
    return states, events


def test_armed_at_start_is_never_taken_over_until_disarmed_and_armed_again(tmp_path):
    cyc = _cycle(tmp_path, "on_arm")
    states, events = _fly(cyc, [True] * 300)          # 3 s of an armed vehicle
    assert set(states) == {State.IDLE}
    assert events == ["start_refused_armed"]          # once, not every cycle
    states, events = _fly(cyc, [False] * 50 + [True] * 50, t0=300)
    assert State.PREFLIGHT in states                   # the pilot's new arming: the go
    assert states[:50] == [State.IDLE] * 50 and states[50] == State.PREFLIGHT
    assert "start_refused_armed" not in events


def test_disarmed_then_armed_starts_and_no_heartbeat_is_not_disarmed(tmp_path):
    cyc = _cycle(tmp_path, "on_arm")
    # no heartbeat, then armed: a missing heartbeat says nothing about arming
    states, events = _fly(cyc, [None] * 20 + [True] * 30)
    assert set(states) == {State.IDLE} and events == ["start_refused_armed"]
    cyc = _cycle(tmp_path, "on_arm")
    states, events = _fly(cyc, [False] * 30)
    assert set(states) == {State.IDLE} and events == []
    states, _ = _fly(cyc, [True] * 10, t0=30)
    assert State.PREFLIGHT in states


def test_auto_starts_whatever_the_arming(tmp_path):
    cyc = _cycle(tmp_path, "auto")
    states, events = _fly(cyc, [True] * 10)
    assert State.PREFLIGHT in states and "start_refused_armed" not in events
