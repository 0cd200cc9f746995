"""Acceptance: MAVSDK (an independent MAVLink implementation) discovers the plant as an autopilot,
receives position/velocity and odometry, arms it, enters offboard attitude control and flies it
(climb above hover thrust, then a tilt); the truth log shows the commanded motion."""

import asyncio
import math

import numpy as np
import pytest
from repc_sim.scenario import load_scenario
from repc_sim.truthlog import read_truth

from ._companion import free_udp_port, plant_process

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")


async def _first(gen, pred, timeout_s=10.0):
    async def take():
        async for item in gen:
            if pred(item):
                return item
        return None

    try:
        return await asyncio.wait_for(take(), timeout_s)
    finally:
        await gen.aclose()


async def _fly(port: int, climb_thrust: float) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    seen = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(20.0)
        assert system is not None
        seen["has_autopilot"] = await system.has_autopilot()
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        seen["pv"] = await _first(
            tel.subscribe_position_velocity_ned(), lambda p: math.isfinite(p.position.down_m)
        )
        seen["odom"] = await _first(tel.subscribe_odometry(), lambda o: math.isfinite(o.q.w))
        await act.arm()
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, climb_thrust))
        await asyncio.sleep(1.3)  # PX4: setpoints must stream for > 1 s before OFFBOARD
        await off.start()
        seen["mode"] = await _first(tel.subscribe_flight_mode(), lambda m: m.name == "OFFBOARD")
        await asyncio.sleep(2.0)
        await off.set_attitude(Attitude(15.0, 0.0, 0.0, climb_thrust))
        await asyncio.sleep(1.5)
    return seen


def test_mavsdk_discovers_arms_and_flies_offboard(tmp_path):
    port = free_udp_port()
    log = tmp_path / "mavsdk.mcap"
    hover = load_scenario("hover").vehicle.hover_throttle()
    climb = hover + 0.08
    with plant_process(
        "--scenario",
        "hover",
        "--mavlink",
        f"udpout:127.0.0.1:{port}",
        "--truth-log",
        str(log),
        "--duration",
        "60",
    ):
        seen = asyncio.run(asyncio.wait_for(_fly(port, climb), 60.0))
    assert seen["has_autopilot"]
    assert seen["pv"] is not None and abs(seen["pv"].position.down_m) < 0.05  # on the ground
    odom = seen["odom"]
    assert odom is not None and len(odom.pose_covariance.covariance_matrix) == 21
    assert seen["mode"] is not None
    truth = read_truth(log)
    offboard = [r for r in truth if r["mode"] == "OFFBOARD" and r["armed"]]
    assert len(offboard) > 200
    t0 = offboard[0]["t_s"]
    climb_phase = [r for r in offboard if r["t_s"] < t0 + 2.0]
    tilt_phase = [r for r in offboard if r["t_s"] > t0 + 2.6]
    # climb above hover thrust: altitude and climb rate grow
    assert -climb_phase[-1]["pos_ned_m"][2] > 0.5
    assert climb_phase[-1]["vel_ned_m_s"][2] < -0.5
    assert abs(climb_phase[-1]["vel_ned_m_s"][1]) < 0.2
    # then a 15 deg right roll: truth attitude ~15 deg, accelerating east (+y)
    last = tilt_phase[-1]
    w, x, y, z = last["q_wxyz"]
    roll = math.degrees(math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    assert abs(roll - 15.0) < 2.0
    assert last["vel_ned_m_s"][1] > 0.5
    assert last["pos_ned_m"][1] - tilt_phase[0]["pos_ned_m"][1] > 0.2
    assert np.isfinite(last["est_pos_ned_m"]).all()
