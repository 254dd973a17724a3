"""pymavlink, imported in one place for MAVLink 2: the dialect's enums and message ids (``mav``),
the connections (``mavutil``), and the autopilots' mode maps that pymavlink keeps in mavutil.

The bridge and the vehicle emulator take every MAVLink number from here, none spelled by hand:
``mav.MAV_CMD_NAV_TAKEOFF``, ``mav.MAVLINK_MSG_ID_HEARTBEAT``, ``mav.COPTER_MODE_GUIDED``...
PX4's custom modes are not in the MAVLink XML (they come from PX4's px4_custom_mode.h), and
pymavlink spells them in mavutil: ``PX4_CUSTOM_MAIN_MODE_*``, ``PX4_CUSTOM_SUB_MODE_AUTO_*``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # mavutil picks the wire version when first imported
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402


def _named(prefix: str) -> dict[int, str]:
    return {getattr(mavutil, name): name.removeprefix(prefix)
            for name in dir(mavutil) if name.startswith(prefix)}


#: PX4 main mode number -> name (MANUAL, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, ...).
PX4_MAIN_MODES: dict[int, str] = _named("PX4_CUSTOM_MAIN_MODE_")
#: PX4 AUTO sub mode number -> name (READY, TAKEOFF, LOITER, MISSION, RTL, LAND, ...).
PX4_AUTO_SUB_MODES: dict[int, str] = _named("PX4_CUSTOM_SUB_MODE_AUTO_")
#: ArduCopter custom_mode number -> name (STABILIZE, GUIDED, LOITER, LAND, ...).
ARDUCOPTER_MODES: dict[int, str] = dict(mavutil.mode_mapping_acm)


def enum_name(enum: str, value: int) -> str:
    """The name of a value of a MAVLink enum without the enum's prefix (``MAV_RESULT``, 2 ->
    "DENIED"); the number itself when the enum does not have it."""
    entry = mav.enums.get(enum, {}).get(int(value))
    if entry is None or entry.name.endswith("_ENUM_END"):
        return str(value)
    return entry.name.removeprefix(f"{enum}_")


__all__ = ["ARDUCOPTER_MODES", "PX4_AUTO_SUB_MODES", "PX4_MAIN_MODES", "enum_name", "mav",
           "mavutil"]
