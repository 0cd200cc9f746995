"""repc-sim command line: bad input -> one clear line and exit 2; SIGTERM -> exit 0 with a
closed truth log; udpin URL (the plant listens)."""

import signal
import subprocess
import time

import pytest
from repc_sim.cli import main
from repc_sim.truthlog import read_truth

from ._companion import free_udp_port, mavutil, plant_command, start_plant, stop_plant


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--scenario", "nosuch"], "scenario = 'nosuch'"),
        (["--scenario", "hover", "--seed", "abc"], "--seed = 'abc'"),
        (["--scenario", "hover", "--seed", "-3"], "--seed = '-3'"),
        (["--scenario", "hover", "--duration", "-1"], "--duration = '-1'"),
        (["--scenario", "hover", "--duration", "nan"], "--duration = 'nan'"),
        (["--scenario", "hover", "--flavour", "inav"], "--flavour = 'inav'"),
        (["--scenario", "hover", "--mavlink", "serial0"], "mavlink = 'serial0'"),
        (["--scenario", "hover", "--lockstep-timeout", "0"], "--lockstep-timeout = '0'"),
        (["--scenario", "hover", "--mavlink", "udpout:127.0.0.1:abc"], "mavlink = 'udpout:127"),
        (["--scenario", "hover", "--truth-log", "/nonexistent/d/t.mcap"], "truth_log = '/nonex"),
        (["--scenario", "hover", "--param", "GUID_OPTIONS"], "--param = 'GUID_OPTIONS'"),
        (["--scenario", "hover", "--param", "GUID_OPTIONS=x"], "--param GUID_OPTIONS = 'x'"),
        (["--scenario", "hover", "--flavour", "ardupilot", "--param", "COM_OF_LOSS_T=1"],
         "--param COM_OF_LOSS_T = 1.0: not in the plant's ardupilot parameter table"),
    ],
)
def test_bad_cli_values_one_line_exit_2(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_bad_scenario_file_via_subprocess(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nvehicle: {preset: quadrotor_0p79kg, mass_kg: zero}\n")
    proc = subprocess.run(
        plant_command("--scenario", str(bad)), capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "vehicle.mass_kg = 'zero'" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1


def test_sigterm_exits_0_and_closes_truth_log_udpin(tmp_path):
    port = free_udp_port()
    log = tmp_path / "t.mcap"
    proc = start_plant(
        "--scenario",
        "hover",
        "--mavlink",
        f"udpin:127.0.0.1:{port}",
        "--truth-log",
        str(log),
        "--seed",
        "1",
    )
    comp = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=42, source_component=191
    )
    try:
        hb = None
        end = time.monotonic() + 20.0
        while hb is None and time.monotonic() < end:
            comp.mav.heartbeat_send(18, 8, 0, 0, 4)  # the plant answers whoever talks to it
            hb = comp.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    finally:
        out, _ = stop_plant(proc)
        comp.close()
    assert proc.returncode == 0
    first = out.splitlines()[0]
    assert f"listening on udpin:127.0.0.1:{port}" in first and "real time" in first
    truth = read_truth(log)
    assert len(truth) > 10 and truth[-1]["t_s"] > truth[0]["t_s"]
    assert all(r["pos_ned_m"] == [0.0, 0.0, 0.0] and not r["armed"] for r in truth)


def test_param_overrides_reach_the_autopilot_table():
    from repc_sim.scenario import load_scenario
    from repc_sim.world import World

    world = World(load_scenario("hover"), "ardupilot", 0, {"GUID_OPTIONS": 8.0})
    assert world.autopilot.params["GUID_OPTIONS"] == 8.0
    assert World(load_scenario("hover"), "ardupilot", 0).autopilot.params["GUID_OPTIONS"] == 0.0
