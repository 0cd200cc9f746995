"""Flight-mode tables of the two autopilot flavours: the name shown in logs, the behaviour the
plant runs, and the HEARTBEAT custom_mode.

PX4: custom_mode = main_mode << 16 | sub_mode << 24 (OFFBOARD = 6 << 16).
ArduPilot Copter: custom_mode = mode number (GUIDED_NOGPS = 20).
Behaviours: hold, land, takeoff, offboard (PX4 attitude setpoints), guided_nogps (ArduPilot
attitude setpoints with its thrust semantics), stabilize (level attitude, idle: no RC sticks).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ModeDef:
    name: str
    behaviour: str
    custom_mode: int


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


PX4_MODES = {
    m.name: m
    for m in (
        ModeDef("POSCTL", "hold", _px4(3)),
        ModeDef("AUTO.LOITER", "hold", _px4(4, 3)),
        ModeDef("AUTO.TAKEOFF", "takeoff", _px4(4, 2)),
        ModeDef("AUTO.LAND", "land", _px4(4, 6)),
        ModeDef("OFFBOARD", "offboard", _px4(6)),
    )
}

ARDUPILOT_MODES = {
    m.name: m
    for m in (
        ModeDef("STABILIZE", "stabilize", 0),
        ModeDef("GUIDED", "hold", 4),
        ModeDef("LOITER", "hold", 5),
        ModeDef("LAND", "land", 9),
        ModeDef("GUIDED_NOGPS", "guided_nogps", 20),
    )
}


@dataclass(frozen=True)
class Flavour:
    """Per-flavour constants."""

    name: str
    modes: dict[str, ModeDef]
    boot_mode: str
    hold_mode: str
    land_mode: str
    takeoff_mode: str
    mav_autopilot: int  # HEARTBEAT.autopilot (MAV_AUTOPILOT_PX4 = 12, ARDUPILOTMEGA = 3)

    def mode_from_request(self, custom_mode: int, sub_mode: int | None = None) -> ModeDef | None:
        """Mode named by a DO_SET_MODE / SET_MODE request, or None if unknown.

        PX4 requests carry main mode (param2) and sub mode (param3); ArduPilot the number.
        """
        if self.name == "px4":
            want = _px4(custom_mode, sub_mode or 0) if sub_mode is not None else custom_mode
            for m in self.modes.values():
                if m.custom_mode == want:
                    return m
            if sub_mode in (None, 0) and custom_mode == 4:
                return self.modes["AUTO.LOITER"]
            return None
        for m in self.modes.values():
            if m.custom_mode == custom_mode:
                return m
        return None


PX4 = Flavour("px4", PX4_MODES, "AUTO.LOITER", "AUTO.LOITER", "AUTO.LAND", "AUTO.TAKEOFF", 12)
ARDUPILOT = Flavour("ardupilot", ARDUPILOT_MODES, "STABILIZE", "LOITER", "LAND", "GUIDED", 3)
FLAVOURS = {"px4": PX4, "ardupilot": ARDUPILOT}
