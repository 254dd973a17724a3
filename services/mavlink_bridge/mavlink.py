"""pymavlink, imported in one place for MAVLink 2: the dialect's enums and message ids (``mav``),
the connections (``mavutil``), and the autopilots' mode maps that pymavlink keeps in mavutil.

The bridge and the vehicle emulator take every MAVLink number from here, none spelled by hand:
``mav.MAV_CMD_NAV_TAKEOFF``, ``mav.MAVLINK_MSG_ID_HEARTBEAT``, ``mav.COPTER_MODE_GUIDED``...
PX4's custom modes are not in the MAVLink XML (they come from PX4's px4_custom_mode.h), and
pymavlink spells them in mavutil: ``PX4_CUSTOM_MAIN_MODE_*``, ``PX4_CUSTOM_SUB_MODE_AUTO_*``.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # mavutil picks the wire version when first imported
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

#: The dialect of every connection (common.xml and ArduPilot's messages), the one imported above.
DIALECT = "ardupilotmega"

_IGNORE_POSITION = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_IGNORE_VELOCITY = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
                    | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
                    | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_IGNORE_REST = (mav.POSITION_TARGET_TYPEMASK_AX_IGNORE | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE
                | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
#: SET_POSITION_TARGET_LOCAL_NED type_mask: use vx, vy, vz; ignore position, acceleration,
#: yaw and yaw rate.
TYPEMASK_VELOCITY_ONLY = _IGNORE_POSITION | _IGNORE_REST
#: The same for x, y, z: ignore velocity, acceleration, yaw and yaw rate.
TYPEMASK_POSITION_ONLY = _IGNORE_VELOCITY | _IGNORE_REST


def signing_key(text: str) -> bytes:
    """The 32-byte MAVLink 2 signing key of a key file's text: 64 hex digits as they are, any
    other text as a passphrase hashed with SHA-256 (MAVProxy's `signing setup PASSPHRASE`)."""
    text = text.strip()
    if not text:
        raise ValueError("the signing key file is empty")
    if re.fullmatch(r"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode()).digest()


def setup_signing(conn, key_file: str | Path) -> None:
    """Sign what conn sends and accept only what is signed with the same key (pymavlink drops
    unsigned and wrongly signed packets as BAD_DATA)."""
    conn.setup_signing(signing_key(Path(key_file).read_text(encoding="utf-8")),
                       sign_outgoing=True, allow_unsigned_callback=None)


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


__all__ = ["ARDUCOPTER_MODES", "DIALECT", "PX4_AUTO_SUB_MODES", "PX4_MAIN_MODES",
           "TYPEMASK_POSITION_ONLY", "TYPEMASK_VELOCITY_ONLY", "enum_name", "mav", "mavutil"]
