"""controller.fixed_delta_x for the fixed-bound baseline: given for the six translational
states it is padded with zeros for the lag model's thrust-acceleration states (they carry no
constraint); any other wrong length is a configuration error naming the field."""

from __future__ import annotations

import numpy as np
import pytest

from repc_companion.config import ConfigError, build_settings
from repc_companion.demo.run import demo_config


def _cfg(tmp_path, fixed):
    cfg = demo_config("linear_noise", "fixed-bound", 14550, 17447, tmp_path, False, "px4", {})
    cfg["controller"]["fixed_delta_x"] = fixed
    return cfg


def test_six_values_are_padded_for_the_lag_model(tmp_path):
    s = build_settings(_cfg(tmp_path, [0.1, 0.1, 0.1, 0.25, 0.25, 0.25]))
    assert s.model.n == 9
    np.testing.assert_array_equal(s.controller.fixed_delta_x,
                                  [0.1, 0.1, 0.1, 0.25, 0.25, 0.25, 0.0, 0.0, 0.0])
    assert s.controller.uncertainty == "fixed"


def test_a_wrong_length_names_the_field(tmp_path):
    with pytest.raises(ConfigError, match="fixed_delta_x"):
        build_settings(_cfg(tmp_path, [0.1, 0.1, 0.1, 0.25]))


def test_the_demo_default_bound_builds(tmp_path):
    cfg = demo_config("linear_noise", "fixed-bound", 14550, 17447, tmp_path, False, "px4", {})
    assert build_settings(cfg).controller.fixed_delta_x.shape == (9,)
