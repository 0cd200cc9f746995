"""W checked in flight, in closed loop on the bundled plant: in the fan field the model errs
about twice what the default W expects 0.25 s ahead (docs/RESULTS.md, "Is W right?"). The
daemon says so (a `process_noise_exceeded` warning, the ratio in telemetry and its summary),
its live figure agrees with `fit-process-noise` on the same log, and with W at the measured
level the same flight raises no warning."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from repc_companion.adaptation.process_noise_command import measure
from repc_companion.demo.run import fly
from repc_companion.telemetry.mcap_log import read_channels


def _fly(tmp_path, *sets):
    log = tmp_path / "flight.mcap"
    args = argparse.Namespace(scenario="fan_wind_circle", controller="robust-epc", seed=0,
                              log=str(log), state_dir=None, realtime=False, flavour="px4",
                              timeout=120.0, json=True,
                              set=["controller.feedforward=false", "mission.laps=2", *sets])
    work = tmp_path / "work"
    work.mkdir()
    summary = fly(args, work)
    ch = read_channels(log)
    return log, summary, ch["repc/sitl1/events"], ch["repc/sitl1/control"]


@pytest.fixture(scope="module")
def default_w(tmp_path_factory):
    return _fly(tmp_path_factory.mktemp("w05"))


def test_the_default_w_is_reported_too_small_in_the_fan_field(default_w):
    log, summary, events, control = default_w
    warn = [e for e in events if e["kind"] == "process_noise_exceeded"]
    assert len(warn) == 1 and warn[0]["severity"] == "warning"
    assert "north" in warn[0]["message"]
    ratios = [m["model_error_ratio"] for m in control if "model_error_ratio" in m]
    assert len(ratios) > 300
    stats = next(e for e in events if e["kind"] == "summary")["data"]
    live_max = np.array(stats["model_error_ratio_max"])
    assert summary["model_error_ratio_max"] == stats["model_error_ratio_max"]   # the demo's
    assert np.all(live_max >= np.max(ratios, axis=0) - 1e-3)
    # The live 10 s average against the offline measurement over the whole flight.
    _s, level, fit = measure(str(log), None)
    offline = fit.level_m_s2 / level
    print(f"\nlive ratio at the end {ratios[-1]}, largest {live_max.tolist()}; offline "
          f"{offline.round(3).tolist()}")
    assert offline[0] > 1.25
    assert np.allclose(ratios[-1], offline, rtol=0.2)


def test_with_w_at_the_measured_level_the_flight_raises_no_warning(default_w, tmp_path):
    _s, _level, fit = measure(str(default_w[0]), None)
    need = np.round(fit.level_m_s2 * 1.1, 3).tolist()
    _log, _summary, events, control = _fly(
        tmp_path, f"controller.process_noise_accel_m_s2={need}")
    assert not [e for e in events if e["kind"] == "process_noise_exceeded"]
    ratios = np.array([m["model_error_ratio"] for m in control if "model_error_ratio" in m])
    assert len(ratios) > 300 and ratios.max() < 1.25
