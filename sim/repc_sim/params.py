"""The small parameter table the plant exposes over PARAM_* (names as in PX4 / ArduPilot).

Values are SI as in the scenario's ``autopilot`` section. INT32 parameters travel PX4-style
(bytewise in the float field) for PX4 and as a cast float for ArduPilot.
"""

from __future__ import annotations

import math
import struct

from repc_sim.errors import bad_value
from repc_sim.scenario import Autopilot as AutopilotCfg

INT_PARAMS = {"COM_OBL_RC_ACT", "GUID_OPTIONS"}


def default_params(flavour: str, cfg: AutopilotCfg) -> dict[str, float]:
    """Initial parameter values of a flavour, from the scenario's autopilot section."""
    if flavour == "px4":
        return {
            "COM_OF_LOSS_T": cfg.offboard_loss_timeout_s,
            "COM_OBL_RC_ACT": 4.0 if cfg.offboard_loss_action == "land" else 5.0,
            "MIS_TAKEOFF_ALT": cfg.takeoff_alt_m,
            "MPC_LAND_SPEED": cfg.land_speed_m_s,
        }
    return {
        "GUID_OPTIONS": float(cfg.guid_options),
        "GUID_TIMEOUT": cfg.guid_timeout_s,
    }


def with_overrides(defaults: dict[str, float], overrides: dict[str, float] | None,
                   flavour: str) -> dict[str, float]:
    """``defaults`` with ``overrides`` applied (the parameters an operator set before the
    flight, e.g. ArduPilot's GUID_OPTIONS). Only parameters of this flavour's table exist;
    any other name is an error naming it and the known ones."""
    out = dict(defaults)
    for name, value in (overrides or {}).items():
        if name not in out:
            raise bad_value(f"--param {name}", value,
                            f"not in the plant's {flavour} parameter table (known: "
                            f"{', '.join(sorted(out))})")
        if not math.isfinite(value):
            raise bad_value(f"--param {name}", value, "must be finite")
        out[name] = float(int(value)) if name in INT_PARAMS else float(value)
    return out


def decode_param_value(flavour: str, name: str, value: float, param_type: int) -> float:
    """Value of a PARAM_SET as a float (PX4 int params are bytewise in the float)."""
    if name in INT_PARAMS and flavour == "px4" and param_type in (5, 6):  # UINT32 / INT32
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


def encode_param_value(flavour: str, name: str, value: float) -> tuple[float, int]:
    """(wire float, MAV_PARAM_TYPE) of a parameter for PARAM_VALUE."""
    if name in INT_PARAMS:
        if flavour == "px4":
            return struct.unpack("<f", struct.pack("<i", int(value)))[0], 6
        return float(int(value)), 6
    return float(value), 9
