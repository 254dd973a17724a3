"""What differs between PX4 and ArduPilot for an offboard controller: modes and commands.

Pure tables and functions (no MAVLink I/O): the bridge turns them into COMMAND_LONG messages.

- Flavour from the vehicle's HEARTBEAT ``autopilot`` field: MAV_AUTOPILOT_PX4 (12) -> "px4",
  MAV_AUTOPILOT_ARDUPILOTMEGA (3) -> "ardupilot"; anything else is not flown.
- PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31 (px4_custom_mode.h). Main
  modes MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7; AUTO sub modes
  READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6. Mode changes: MAV_CMD_DO_SET_MODE
  with param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main mode, param3 = sub mode.
- ArduCopter custom_mode is the mode number: STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4,
  LOITER 5, RTL 6, LAND 9, BRAKE 17. Mode changes: MAV_CMD_DO_SET_MODE with param1 =
  MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = the mode number.
- The operator's actions (pb.VehicleAction) as commands:

  ============  ==========================================  =================================
  action        PX4                                         ArduPilot
  ============  ==========================================  =================================
  ARM / DISARM  MAV_CMD_COMPONENT_ARM_DISARM p1 = 1 / 0     the same
  TAKEOFF       MAV_CMD_NAV_TAKEOFF, p7 = altitude AMSL     MAV_CMD_NAV_TAKEOFF, p7 = altitude
                (home AMSL + the altitude)                  above home (GUIDED, armed)
  ENGAGE        OFFBOARD (after >= 1 s of setpoints)        GUIDED
  HOLD          AUTO.LOITER                                 LOITER
  LAND          MAV_CMD_NAV_LAND                            LAND mode
  ============  ==========================================  =================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from activeteleop.services.mavlink_bridge.mavlink import (
    ARDUCOPTER_MODES,
    PX4_AUTO_SUB_MODES,
    PX4_MAIN_MODES,
    enum_name,
    mav,
    mavutil,
)

PX4 = "px4"
ARDUPILOT = "ardupilot"

#: The PX4 modes the bridge asks for, as (main, sub) from pymavlink's px4_map.
PX4_MODES = {name: mavutil.px4_map[key][1:] for name, key in (
    ("OFFBOARD", "OFFBOARD"), ("AUTO.LOITER", "LOITER"), ("AUTO.LAND", "LAND"),
    ("AUTO.TAKEOFF", "TAKEOFF"), ("POSCTL", "POSCTL"))}
ARDUCOPTER_NUMBERS = {name: n for n, name in ARDUCOPTER_MODES.items()}

#: The mode in which each autopilot follows the bridge's velocity setpoints.
ENGAGED_MODE = {PX4: "OFFBOARD", ARDUPILOT: "GUIDED"}
HOLD_MODE = {PX4: "AUTO.LOITER", ARDUPILOT: "LOITER"}


def flavour(autopilot: int) -> str | None:
    """"px4" or "ardupilot" from a HEARTBEAT's autopilot field; None for anything else."""
    return {mav.MAV_AUTOPILOT_PX4: PX4,
            mav.MAV_AUTOPILOT_ARDUPILOTMEGA: ARDUPILOT}.get(int(autopilot))


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) << 16) | (int(sub) << 24)


def mode_name(flavour_: str, custom_mode: int) -> str:
    """The mode of a HEARTBEAT's custom_mode, e.g. "OFFBOARD", "AUTO.LOITER", "GUIDED"."""
    custom_mode = int(custom_mode)
    if flavour_ == PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main, f"MAIN{main}")
        if main == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO:
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, f'SUB{sub}')}"
        return name
    if flavour_ == ARDUPILOT:
        return ARDUCOPTER_MODES.get(custom_mode, f"MODE{custom_mode}")
    return f"CUSTOM{custom_mode}"


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG: the MAV_CMD and its seven parameters."""

    command: int
    params: tuple[float, float, float, float, float, float, float]

    @property
    def name(self) -> str:
        return enum_name("MAV_CMD", self.command)


def _command(command: int, *params: float) -> Command:
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return Command(command, tuple(p))  # type: ignore[arg-type]


def set_mode(flavour_: str, mode: str) -> Command:
    """MAV_CMD_DO_SET_MODE for a mode name of PX4_MODES or ARDUCOPTER_MODES."""
    if flavour_ == PX4:
        main, sub = PX4_MODES[mode]
        return _command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
    if flavour_ == ARDUPILOT:
        return _command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        ARDUCOPTER_NUMBERS[mode])
    raise ValueError(f"no modes for autopilot {flavour_!r}")


def arm(on: bool) -> Command:
    return _command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if on else 0.0)


def takeoff(flavour_: str, altitude_m: float, home_amsl_m: float | None) -> Command:
    """MAV_CMD_NAV_TAKEOFF to altitude_m above home (PX4 wants it AMSL: home + altitude; NaN,
    PX4's own default, while the home altitude is not known)."""
    if flavour_ == PX4:
        p7 = math.nan if home_amsl_m is None else home_amsl_m + altitude_m
        return _command(mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, p7)
    return _command(mav.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, altitude_m)


def land(flavour_: str) -> Command:
    if flavour_ == ARDUPILOT:
        return set_mode(ARDUPILOT, "LAND")
    return _command(mav.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)


def message_interval(message_id: int, hz: float) -> Command:
    """MAV_CMD_SET_MESSAGE_INTERVAL: message_id at hz (interval in microseconds)."""
    return _command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, round(1e6 / hz))


def request_message(message_id: int) -> Command:
    return _command(mav.MAV_CMD_REQUEST_MESSAGE, message_id)
