"""The two autopilot flavours of the emulator: mode tables, custom_mode encoding and rules.

Pure data and arithmetic, no I/O: the MAVLink numbers and PX4's custom modes come from
pymavlink (services.mavlink_bridge.mavlink: its ardupilotmega dialect and mavutil), as for
the bridge; the numbers below say what they are.

MAVLink numbers (common.xml)
----------------------------
HEARTBEAT.type MAV_TYPE_QUADROTOR = 2; HEARTBEAT.autopilot MAV_AUTOPILOT_ARDUPILOTMEGA = 3,
MAV_AUTOPILOT_PX4 = 12; base_mode flags MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1,
MAV_MODE_FLAG_AUTO_ENABLED = 4, MAV_MODE_FLAG_GUIDED_ENABLED = 8,
MAV_MODE_FLAG_STABILIZE_ENABLED = 16, MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64,
MAV_MODE_FLAG_SAFETY_ARMED = 128.

PX4 (MAV_AUTOPILOT_PX4)
-----------------------
``custom_mode`` is PX4's ``px4_custom_mode`` union: main mode in bits 16-23, sub mode in bits
24-31, bits 0-15 zero: ``custom_mode = main << 16 | sub << 24`` (`px4_custom_mode`). Main
modes: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7 (RATTITUDE 8 is
not modelled). AUTO sub modes: READY 1, TAKEOFF 2, LOITER 3 (the "Hold" mode), MISSION 4,
RTL 5, LAND 6 (FOLLOW_TARGET 8 and RTGS 7 are not modelled). The emulator uses sub mode 0 for
every main mode but AUTO and ignores the sub mode requested for them (real PX4 has a few, e.g.
POSCTL's orbit). MAV_CMD_DO_SET_MODE carries param1 = base_mode (must have CUSTOM_MODE_ENABLED),
param2 = main mode, param3 = sub mode; SET_MODE carries the whole 32-bit custom_mode.

Modelled modes (name, custom_mode, behaviour, arming allowed):

===============  ============  ==========  ========================================
MANUAL           1 << 16       hold        no  (real PX4 needs manual control)
ALTCTL           2 << 16       hold        yes
POSCTL           3 << 16       hold        yes
AUTO.TAKEOFF     4<<16|2<<24   takeoff     yes (the climb starts when armed)
AUTO.LOITER      4<<16|3<<24   hold        yes (initial mode: PX4 "Hold")
AUTO.RTL         4<<16|5<<24   rtl         no
AUTO.LAND        4<<16|6<<24   land        no
ACRO             5 << 16       hold        no
OFFBOARD         6 << 16       external    yes, only with a setpoint stream (below)
STABILIZED       7 << 16       hold        no
===============  ============  ==========  ========================================

PX4 rules in the emulator:

- The setpoint stream: every SET_POSITION_TARGET_LOCAL_NED addressed to the vehicle (in a
  supported frame) counts, in any mode, armed or not. The stream is *present* at time t when
  at least `OFFBOARD_MIN_SETPOINTS` (2) setpoints arrived in the last `OFFBOARD_WINDOW_S` (1.0 s)
  and the newest is at most `OFFBOARD_LOSS_S` (0.5 s) old; that is PX4's "more than 2 Hz"
  stated as a count. Switching to OFFBOARD without the stream: TEMPORARILY_REJECTED; arming
  in OFFBOARD without it: DENIED.
- In OFFBOARD, the newest setpoint older than `OFFBOARD_LOSS_S` (0.5 s, checked at every
  integration step) -> AUTO.LOITER (hold where the vehicle stops) and a STATUSTEXT warning.
  This applies armed or disarmed. Real PX4 waits COM_OF_LOSS_T (1.0 s by default in recent
  releases) and then runs the configured offboard-loss action (COM_OBL_RC_ACT), which is not
  always Hold.
- In OFFBOARD the vehicle flies the setpoints, also from the ground (a setpoint climbing lifts
  it off, as PX4 does). A new stream after a fallback does not re-enter OFFBOARD by itself.
- MAV_CMD_NAV_TAKEOFF: param7 is the AMSL altitude (PX4's convention; NaN: home +
  MIS_TAKEOFF_ALT), raised to at least home + `PX4_MIS_TAKEOFF_ALT` (2.5 m, PX4's default) and
  never below the current altitude; the vehicle switches to AUTO.TAKEOFF (also when disarmed:
  the climb starts once armed), climbs at `PX4_TAKEOFF_SPEED` (1.5 m/s, MPC_TKO_SPEED), and
  within `TAKEOFF_DONE_M` (0.3 m) of the target switches to AUTO.LOITER holding the target.
  Switching to AUTO.TAKEOFF by mode uses the default altitude.
- Landing (AUTO.LAND, or the end of AUTO.RTL) descends at `PX4_LAND_SPEED` (0.7 m/s,
  MPC_LAND_SPEED) and disarms `PX4_DISARM_AFTER_LAND_S` (2.0 s, COM_DISARM_LAND's default in
  recent releases) after touchdown; the mode stays AUTO.LAND.
- Mode changes need no RC, no preflight checks and no position estimate here; real PX4 refuses
  manual modes (and arming in them) without manual control and runs preflight checks.

ArduPilot (ArduCopter, MAV_AUTOPILOT_ARDUPILOTMEGA)
---------------------------------------------------
``custom_mode`` is the Copter mode number: STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5,
RTL 6, LAND 9, POSHOLD 16, BRAKE 17 (the rest of Copter's table, e.g. ACRO 1, CIRCLE 7,
SMART_RTL 21, is not modelled; AUTO neither: there are no missions). MAV_CMD_DO_SET_MODE:
param1 = base_mode (must have CUSTOM_MODE_ENABLED), param2 = mode number; SET_MODE: custom_mode
= the mode number, answered with a COMMAND_ACK whose ``command`` is 11 (SET_MODE's message id),
as ArduPilot does.

===============  ====  ==========  =======================================
STABILIZE        0     hold        yes (initial mode, as ArduCopter boots)
ALT_HOLD         2     hold        yes
GUIDED           4     external    yes
LOITER           5     hold        yes
RTL              6     rtl         no
LAND             9     land        no
POSHOLD          16    hold        yes
BRAKE            17    hold        no
===============  ====  ==========  =======================================

ArduPilot rules in the emulator:

- GUIDED accepts setpoints at any time (no stream needed to enter it or to arm in it). They are
  acted on when armed and in the air; on the ground they are ignored (take off with
  MAV_CMD_NAV_TAKEOFF first, as on ArduCopter). Setpoints received in other modes are ignored.
- A setpoint that uses a velocity on some axis and no position times out after
  `guided_timeout_s` (default `ARDUPILOT_GUIDED_TIMEOUT_S`, 0.5 s, configurable with
  ``--guided-timeout``): the vehicle stops (velocity setpoint 0, then holds where it stopped) and
  stays in GUIDED, with an informational STATUSTEXT (the STATUSTEXT is the emulator's own). Real
  ArduCopter uses 3 s (GUIDED_POSVEL_TIMEOUT_MS). Position setpoints do not time out.
- MAV_CMD_NAV_TAKEOFF: only in GUIDED, armed and on the ground (else DENIED); param7 is the
  altitude above home in m (must be > 0); climbs at `ARDUPILOT_TAKEOFF_SPEED` (1.5 m/s; real
  WPNAV_SPEED_UP, 2.5 m/s by default) and holds at the target in GUIDED. Real ArduCopter also
  takes off in other modes with a user takeoff (e.g. LOITER) and answers FAILED.
- Landing (LAND, or the end of RTL) descends at `ARDUPILOT_LAND_SPEED` (0.5 m/s, LAND_SPEED
  50 cm/s) and disarms `ARDUPILOT_DISARM_AFTER_LAND_S` (1.0 s) after touchdown.

Both flavours
-------------
- Arming with MAV_CMD_COMPONENT_ARM_DISARM param1 = 1: ACCEPTED when already armed or the mode
  allows it (table above); param2 = 2989 (the force magic) skips the mode rule. Otherwise
  DENIED (real PX4 answers TEMPORARILY_REJECTED, real ArduPilot FAILED).
- Disarming (param1 = 0): on the ground always; in the air only with param2 = 21196 (the force
  magic), which puts the vehicle on the ground at once (no fall is modelled); else DENIED
  (real PX4: TEMPORARILY_REJECTED, real ArduPilot: FAILED).
- A mode number the flavour does not model (or a base_mode without CUSTOM_MODE_ENABLED:
  UNSUPPORTED) is DENIED.
- "hold" modes with no pilot input: in the air the vehicle holds where it stops; armed on the
  ground it stays there (sticks centred, no throttle). Real ALTCTL/ALT_HOLD/STABILIZE would
  drift, and real STABILIZE/MANUAL hold nothing without a pilot.
- RTL flies straight home at the current altitude at `RTL_SPEED` (5 m/s) and lands there; the
  real autopilots first climb to their return altitude (RTL_RETURN_ALT, RTL_ALT).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from activeteleop.services.mavlink_bridge.mavlink import mav, mavutil


class _Px4Main:
    """PX4's main modes, as pymavlink spells them (mavutil.PX4_CUSTOM_MAIN_MODE_*)."""

    MANUAL = mavutil.PX4_CUSTOM_MAIN_MODE_MANUAL
    ALTCTL = mavutil.PX4_CUSTOM_MAIN_MODE_ALTCTL
    POSCTL = mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL
    AUTO = mavutil.PX4_CUSTOM_MAIN_MODE_AUTO
    ACRO = mavutil.PX4_CUSTOM_MAIN_MODE_ACRO
    OFFBOARD = mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD
    STABILIZED = mavutil.PX4_CUSTOM_MAIN_MODE_STABILIZED


class _Px4AutoSub:
    """PX4's AUTO sub modes (mavutil.PX4_CUSTOM_SUB_MODE_AUTO_*)."""

    TAKEOFF = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF
    LOITER = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER
    RTL = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL
    LAND = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND

#: MAV_CMD_COMPONENT_ARM_DISARM param2 magic numbers (PX4 and ArduPilot).
FORCE_ARM_MAGIC = 2989
FORCE_DISARM_MAGIC = 21196

# --- PX4 ------------------------------------------------------------------------------------
#: The OFFBOARD stream rule: at least this many setpoints ...
OFFBOARD_MIN_SETPOINTS = 2
#: ... in this window (s) ...
OFFBOARD_WINDOW_S = 1.0
#: ... and the newest at most this old (s); in OFFBOARD, older -> AUTO.LOITER.
OFFBOARD_LOSS_S = 0.5
PX4_MIS_TAKEOFF_ALT = 2.5
PX4_TAKEOFF_SPEED = 1.5
PX4_LAND_SPEED = 0.7
PX4_DISARM_AFTER_LAND_S = 2.0

# --- ArduPilot ------------------------------------------------------------------------------
ARDUPILOT_GUIDED_TIMEOUT_S = 0.5
ARDUPILOT_TAKEOFF_SPEED = 1.5
ARDUPILOT_LAND_SPEED = 0.5
ARDUPILOT_DISARM_AFTER_LAND_S = 1.0

# --- shared ---------------------------------------------------------------------------------
#: A takeoff is complete within this distance (m) of its target altitude.
TAKEOFF_DONE_M = 0.3
#: RTL's horizontal speed (m/s).
RTL_SPEED = 5.0


class Behaviour(Enum):
    """What the vehicle does in a mode."""

    HOLD = "hold"  #: hold where it stops (on the ground: stay there)
    EXTERNAL = "external"  #: fly SET_POSITION_TARGET_LOCAL_NED setpoints (OFFBOARD, GUIDED)
    TAKEOFF = "takeoff"  #: climb to the takeoff altitude
    LAND = "land"  #: descend and land where it is
    RTL = "rtl"  #: fly home at the current altitude, then land


@dataclass(frozen=True)
class Mode:
    """One flight mode: its name, HEARTBEAT custom_mode, behaviour and arming rule.

    ``base_flags`` are the informational HEARTBEAT base_mode flags the real autopilot reports
    in this mode (CUSTOM_MODE_ENABLED and SAFETY_ARMED are added by the vehicle).
    """

    name: str
    custom_mode: int
    behaviour: Behaviour
    can_arm: bool
    base_flags: int = 0


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's 32-bit custom_mode from a main mode (bits 16-23) and a sub mode (bits 24-31)."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main/sub mode out of range: {main}, {sub}")
    return (main << 16) | (sub << 24)


def px4_decode(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def _param_int(value: float) -> int | None:
    """A float command parameter as an int, None when not finite."""
    if not math.isfinite(value):
        return None
    return int(round(value))


@dataclass(frozen=True)
class Flavour:
    """One autopilot flavour: its mode table and the rules the vehicle model applies.

    Rule fields (see the module docstring for the full statement):

    - ``stream_rule``: OFFBOARD needs a setpoint stream to be entered or armed in (PX4).
    - ``external_loss_to_hold``: losing the setpoints in the external mode switches to
      ``hold_mode`` (PX4); otherwise the vehicle stops in the external mode (ArduPilot).
    - ``count_setpoints_any_mode``: setpoints count for the stream rule in any mode (PX4).
    - ``external_from_ground``: external setpoints are flown from the ground too (PX4); else
      they are ignored until airborne (ArduPilot: take off first).
    - ``position_setpoints_time_out``: position setpoints time out too (PX4: any setpoint is
      proof of life); ArduPilot times out only velocity setpoints.
    - ``takeoff_amsl``: MAV_CMD_NAV_TAKEOFF param7 is AMSL (PX4) or above home (ArduPilot).
    - ``takeoff_mode``: the mode a takeoff switches to (PX4 AUTO.TAKEOFF), or None: the takeoff
      runs inside the external mode, which it requires (ArduPilot GUIDED).
    - ``after_takeoff_mode``: the mode once the takeoff is complete (PX4 AUTO.LOITER), or None
      (stay).
    """

    name: str
    autopilot: int
    modes: tuple[Mode, ...]
    initial_mode: str
    external_mode: str
    hold_mode: str
    land_mode: str
    rtl_mode: str
    takeoff_mode: str | None
    after_takeoff_mode: str | None
    stream_rule: bool
    external_loss_to_hold: bool
    count_setpoints_any_mode: bool
    external_from_ground: bool
    position_setpoints_time_out: bool
    takeoff_amsl: bool
    default_takeoff_alt_m: float
    takeoff_speed: float
    land_speed: float
    disarm_after_land_s: float
    setpoint_timeout_s: float
    set_mode_ack_command: int  #: COMMAND_ACK.command answering a SET_MODE message
    _by_custom: dict[int, Mode] = field(init=False, repr=False, compare=False)
    _by_name: dict[str, Mode] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_custom", {m.custom_mode: m for m in self.modes})
        object.__setattr__(self, "_by_name", {m.name: m for m in self.modes})

    def mode(self, name: str) -> Mode:
        """The mode called ``name`` (KeyError if the flavour has none)."""
        return self._by_name[name]

    def mode_by_custom(self, custom_mode: int) -> Mode | None:
        """The modelled mode with this HEARTBEAT custom_mode, or None."""
        return self._by_custom.get(custom_mode)

    def custom_mode_from_command(self, param1: float, param2: float,
                                 param3: float) -> int | None:
        """custom_mode requested by MAV_CMD_DO_SET_MODE's params, None if malformed.

        The base_mode check (param1 & CUSTOM_MODE_ENABLED) is the caller's.
        """
        if self.name == "px4":
            main, sub = _param_int(param2), _param_int(param3)
            if main is None or not 0 <= main <= 255:
                return None
            if main != _Px4Main.AUTO:
                sub = 0  # PX4 ignores the sub mode of every main mode but AUTO
            if sub is None or not 0 <= sub <= 255:
                return None
            return px4_custom_mode(main, sub)
        number = _param_int(param2)
        if number is None or number < 0:
            return None
        return number

    def normalise_custom_mode(self, custom_mode: int) -> int:
        """A SET_MODE custom_mode as the table spells it (PX4: sub mode 0 outside AUTO)."""
        if self.name == "px4":
            main, sub = px4_decode(custom_mode)
            return px4_custom_mode(main, sub if main == _Px4Main.AUTO else 0)
        return custom_mode


_PX4_MANUAL_FLAGS = mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_PX4_AUTO_FLAGS = (mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
                   | mav.MAV_MODE_FLAG_GUIDED_ENABLED)

_pm = px4_custom_mode
_MAIN, _SUB = _Px4Main, _Px4AutoSub

PX4 = Flavour(
    name="px4",
    autopilot=mav.MAV_AUTOPILOT_PX4,
    modes=(
        Mode("MANUAL", _pm(_MAIN.MANUAL), Behaviour.HOLD, False, _PX4_MANUAL_FLAGS),
        Mode("ALTCTL", _pm(_MAIN.ALTCTL), Behaviour.HOLD, True, _PX4_MANUAL_FLAGS),
        Mode("POSCTL", _pm(_MAIN.POSCTL), Behaviour.HOLD, True, _PX4_MANUAL_FLAGS),
        Mode("AUTO.TAKEOFF", _pm(_MAIN.AUTO, _SUB.TAKEOFF), Behaviour.TAKEOFF, True,
             _PX4_AUTO_FLAGS),
        Mode("AUTO.LOITER", _pm(_MAIN.AUTO, _SUB.LOITER), Behaviour.HOLD, True, _PX4_AUTO_FLAGS),
        Mode("AUTO.RTL", _pm(_MAIN.AUTO, _SUB.RTL), Behaviour.RTL, False, _PX4_AUTO_FLAGS),
        Mode("AUTO.LAND", _pm(_MAIN.AUTO, _SUB.LAND), Behaviour.LAND, False, _PX4_AUTO_FLAGS),
        Mode("ACRO", _pm(_MAIN.ACRO), Behaviour.HOLD, False,
             mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED),
        Mode("OFFBOARD", _pm(_MAIN.OFFBOARD), Behaviour.EXTERNAL, True, _PX4_AUTO_FLAGS),
        Mode("STABILIZED", _pm(_MAIN.STABILIZED), Behaviour.HOLD, False, _PX4_MANUAL_FLAGS),
    ),
    initial_mode="AUTO.LOITER",
    external_mode="OFFBOARD",
    hold_mode="AUTO.LOITER",
    land_mode="AUTO.LAND",
    rtl_mode="AUTO.RTL",
    takeoff_mode="AUTO.TAKEOFF",
    after_takeoff_mode="AUTO.LOITER",
    stream_rule=True,
    external_loss_to_hold=True,
    count_setpoints_any_mode=True,
    external_from_ground=True,
    position_setpoints_time_out=True,
    takeoff_amsl=True,
    default_takeoff_alt_m=PX4_MIS_TAKEOFF_ALT,
    takeoff_speed=PX4_TAKEOFF_SPEED,
    land_speed=PX4_LAND_SPEED,
    disarm_after_land_s=PX4_DISARM_AFTER_LAND_S,
    setpoint_timeout_s=OFFBOARD_LOSS_S,
    # PX4 turns SET_MODE into MAV_CMD_DO_SET_MODE and acks that
    set_mode_ack_command=mav.MAV_CMD_DO_SET_MODE,
)

_AP_FLAGS = mav.MAV_MODE_FLAG_STABILIZE_ENABLED | mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_AP_GUIDED_FLAGS = _AP_FLAGS | mav.MAV_MODE_FLAG_GUIDED_ENABLED

ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=(
        Mode("STABILIZE", mav.COPTER_MODE_STABILIZE, Behaviour.HOLD, True, _AP_FLAGS),
        Mode("ALT_HOLD", mav.COPTER_MODE_ALT_HOLD, Behaviour.HOLD, True, _AP_FLAGS),
        Mode("GUIDED", mav.COPTER_MODE_GUIDED, Behaviour.EXTERNAL, True, _AP_GUIDED_FLAGS),
        Mode("LOITER", mav.COPTER_MODE_LOITER, Behaviour.HOLD, True, _AP_GUIDED_FLAGS),
        Mode("RTL", mav.COPTER_MODE_RTL, Behaviour.RTL, False, _AP_GUIDED_FLAGS),
        Mode("LAND", mav.COPTER_MODE_LAND, Behaviour.LAND, False, _AP_FLAGS),
        Mode("POSHOLD", mav.COPTER_MODE_POSHOLD, Behaviour.HOLD, True, _AP_GUIDED_FLAGS),
        Mode("BRAKE", mav.COPTER_MODE_BRAKE, Behaviour.HOLD, False, _AP_GUIDED_FLAGS),
    ),
    initial_mode="STABILIZE",
    external_mode="GUIDED",
    hold_mode="BRAKE",
    land_mode="LAND",
    rtl_mode="RTL",
    takeoff_mode=None,
    after_takeoff_mode=None,
    stream_rule=False,
    external_loss_to_hold=False,
    count_setpoints_any_mode=False,
    external_from_ground=False,
    position_setpoints_time_out=False,
    takeoff_amsl=False,
    default_takeoff_alt_m=0.0,  # unused: an ArduPilot takeoff needs its param7 (> 0)
    takeoff_speed=ARDUPILOT_TAKEOFF_SPEED,
    land_speed=ARDUPILOT_LAND_SPEED,
    disarm_after_land_s=ARDUPILOT_DISARM_AFTER_LAND_S,
    setpoint_timeout_s=ARDUPILOT_GUIDED_TIMEOUT_S,
    set_mode_ack_command=11,  # ArduPilot acks SET_MODE with command = MAVLINK_MSG_ID_SET_MODE
)

FLAVOURS: dict[str, Flavour] = {"px4": PX4, "ardupilot": ARDUPILOT}


def flavour(name: str) -> Flavour:
    """The flavour called ``name`` ("px4" or "ardupilot")."""
    try:
        return FLAVOURS[name]
    except KeyError:
        raise ValueError(f"unknown flavour {name!r}; expected one of {sorted(FLAVOURS)}") from None
