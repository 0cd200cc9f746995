"""ControlCycle's reference for the lag model: [p, v] from the mission, and for the thrust-
acceleration states the input that holds it, hover plus the learned compensation u_c (the
DARE terminal weight weights those states; tests/adaptation/test_closed_loop.py shows the
offset a hover-only reference leaves)."""

from __future__ import annotations

import numpy as np

from repc_companion.config import build_settings
from repc_companion.demo.run import demo_config
from repc_companion.service.cycle import ControlCycle
from repc_companion.vehicle.constants import GRAVITY_M_S2


def _cycle(tmp_path) -> ControlCycle:
    cfg = demo_config("crosswind_linear", "robust-epc", 14550, 17447, tmp_path, False, "px4",
                      {})
    return ControlCycle(build_settings(cfg))


def test_lag_states_reference_the_compensated_hover(tmp_path):
    cyc = _cycle(tmp_path)
    assert cyc.ctrl.model.n == 9 and cyc.ctrl.s.terminal == "dare"
    x = np.zeros(9)
    x[:3] = [0.1, -1.8, -1.0]
    u_c = np.array([-1.9, 0.05, 0.2])
    ref = cyc._reference(None, x, u_c)
    np.testing.assert_allclose(ref[:, 6:9], np.tile([-1.9, 0.05, -GRAVITY_M_S2 + 0.2],
                                                    (ref.shape[0], 1)))
    np.testing.assert_array_equal(ref[:, :3], np.tile(x[:3], (ref.shape[0], 1)))


def test_no_or_non_finite_compensation_leaves_hover(tmp_path):
    cyc = _cycle(tmp_path)
    x = np.zeros(9)
    for u_c in (None, np.array([np.nan, 0.0, 0.0])):
        ref = cyc._reference(None, x, u_c)
        np.testing.assert_array_equal(ref[:, 6:9],
                                      np.tile([0.0, 0.0, -GRAVITY_M_S2], (ref.shape[0], 1)))
