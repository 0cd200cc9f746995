"""The small parameter table the plant exposes over PARAM_* (names as in PX4 / ArduPilot).

Values are SI as in the scenario's ``autopilot`` section. INT32 parameters travel PX4-style
(bytewise in the float field) for PX4 and as a cast float for ArduPilot.
"""

from __future__ import annotations

import struct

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
