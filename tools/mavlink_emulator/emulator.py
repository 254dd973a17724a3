"""The emulator's MAVLink side: one pymavlink connection, the loop, commands and streams.

MAVLink 2 (services.mavlink_bridge.mavlink sets ``MAVLINK20=1`` before importing mavutil), dialect
``ardupilotmega`` (it includes common). The vehicle is system ``--system-id`` (1), component 1
(MAV_COMP_ID_AUTOPILOT1). Any pymavlink URL works: ``udpout:HOST:PORT`` sends to where an
offboard program listens (as PX4 SITL sends to UDP 14540) and answers from the same socket;
``udpin:HOST:PORT`` listens and answers whoever sent to it (nothing goes out before the first
datagram arrives); ``tcp:``/``tcpin:`` as pymavlink defines them.

Loop (`Emulator.run`)
---------------------
Every 1/``rate_hz`` s (50 Hz) of the monotonic clock: integrate the vehicle to now
(`vehicle.Vehicle.advance`), send the STATUSTEXTs it produced, send the streams that are due,
write the state line. Between ticks it waits on the socket and handles each message at once,
stamped with its time of receipt (the vehicle integrates up to it first), so a COMMAND_ACK
leaves within the handling of its command. A tick that falls behind is skipped, not replayed.
``time_boot_ms`` counts from the Emulator's creation (the process start); a restart is a new
process with a new clock, new sequence numbers and, for ``udpout``, a new source port.

Received messages
-----------------
Messages for another system (target_system not 0 and not ours) or another component
(target_component not 0 and not 1) are ignored.

- COMMAND_LONG and COMMAND_INT (param5..7 = x, y, z) are answered with COMMAND_ACK
  (command, result, progress 0, result_param2 0, target = the sender):

  ==============================  ===========================================================
  COMPONENT_ARM_DISARM (400)      param1 1 arm / 0 disarm (else UNSUPPORTED), param2 the force
                                  magic (2989 arm, 21196 disarm); rules in `flavours`
  DO_SET_MODE (176)               param1 base_mode without CUSTOM_MODE_ENABLED: UNSUPPORTED;
                                  PX4 param2 main / param3 sub mode, ArduPilot param2 the mode
  NAV_TAKEOFF (22)                param7 the altitude (PX4 AMSL, ArduPilot above home)
  NAV_LAND (21)                   the land mode, ACCEPTED
  NAV_RETURN_TO_LAUNCH (20)       the RTL mode, ACCEPTED
  SET_MESSAGE_INTERVAL (511)      param1 message id (a stream below, else DENIED), param2 the
                                  interval in us: -1 disables, 0 restores the default, > 0
                                  sets it (< -1 or NaN: DENIED); it takes effect at once
  GET_MESSAGE_INTERVAL (510)      ACK, then MESSAGE_INTERVAL (-1 when disabled)
  REQUEST_MESSAGE (512)           param1 a stream's id (below, GPS_GLOBAL_ORIGIN included) or
                                  AUTOPILOT_VERSION (148): ACK, then the message once; else
                                  DENIED
  REQUEST_AUTOPILOT_CAPABILITIES  (520) param1 = 1: ACK, then AUTOPILOT_VERSION
  anything else                   UNSUPPORTED
  ==============================  ===========================================================

- SET_MODE: base_mode must have CUSTOM_MODE_ENABLED (else UNSUPPORTED); custom_mode is the
  flavour's (PX4: main << 16 | sub << 24); answered with a COMMAND_ACK whose command is 176
  (PX4, which turns SET_MODE into DO_SET_MODE) or 11 (ArduPilot, SET_MODE's message id).
- SET_POSITION_TARGET_LOCAL_NED: to `vehicle.Vehicle.setpoint` (frames, type_mask rules there).
- Anything else (heartbeats of the ground station included) is ignored.

Streams (interval changed by SET_MESSAGE_INTERVAL; nothing goes faster than the loop rate)
-----------------------------------------------------------------------------------------
=====================  =======  ===========================================================
HEARTBEAT (0)          1 Hz     type QUADROTOR, autopilot PX4 (12) / ARDUPILOTMEGA (3),
                                base_mode CUSTOM_MODE_ENABLED | the mode's flags | SAFETY_ARMED
                                when armed, custom_mode, system_status STANDBY / ACTIVE,
                                mavlink_version 3
SYS_STATUS (1)         1 Hz     gyro, accel, mag, baro, GPS present/enabled/healthy, 12.6 V,
                                current and remaining unknown (-1)
ATTITUDE (30)          10 Hz    level, yaw 0, rates 0 (attitude is not modelled)
LOCAL_POSITION_NED     10 Hz    x, y, z (m), vx, vy, vz (m/s), local NED about home
(32)
GLOBAL_POSITION_INT    10 Hz    lat/lon (degE7) flat-earth from home (`vehicle.ned_to_global`),
(33)                            alt AMSL and relative_alt (mm), vx/vy/vz (cm/s), hdg 0 (cdeg)
HOME_POSITION (242)    0.5 Hz   the home point; local x, y, z = 0; q identity
GPS_GLOBAL_ORIGIN      off      the local origin (= home): lat/lon (degE7), alt AMSL (mm);
(49)                            on request (REQUEST_MESSAGE) or SET_MESSAGE_INTERVAL
EXTENDED_SYS_STATE     1 Hz     vtol_state UNDEFINED, landed_state (ON_GROUND, TAKEOFF,
(245)                           IN_AIR, LANDING)
=====================  =======  ===========================================================

Plus COMMAND_ACK per command, STATUSTEXT (severity, up to 50 ASCII characters) on mode changes,
refusals, failsafes, arming and landing, and AUTOPILOT_VERSION on request (capabilities
MAVLINK2 | COMMAND_INT | SET_POSITION_TARGET_LOCAL_NED, versions 0, uid = the system id).

State lines
-----------
Unless ``state_interval_s`` is 0, one JSON object per line on ``state_out`` (stdout) every
0.1 s: `vehicle.Vehicle.snapshot` plus ``time_boot_ms``, ``lat``, ``lon``, ``alt``. The first
line is ``{"event": "ready", "local": "HOST:PORT" or null, "url": ..., "pid": ...}`` once the
connection is open and the first heartbeat has been sent. When stdout is a pipe, ``__main__``
makes it non-blocking and drops a line the reader has no room for, so a reader that never reads
cannot stall the vehicle; a closed pipe stops the lines, not the vehicle. Logs go to stderr
(little: one line per STATUSTEXT).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from activeteleop.services.mavlink_bridge.mavlink import DIALECT, mav, mavutil, setup_signing
from activeteleop.tools.mavlink_emulator.flavours import (
    Flavour,
)
from activeteleop.tools.mavlink_emulator.vehicle import (
    Home,
    Result,
    Vehicle,
    VehicleConfig,
    ned_to_global,
)

_log = logging.getLogger(__name__)


#: Default stream intervals (s) by message id; None: off until SET_MESSAGE_INTERVAL.
DEFAULT_INTERVALS_S: dict[int, float | None] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: None,
}

_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mav.MAV_SYS_STATUS_SENSOR_GPS)


@dataclass
class _Stream:
    interval_s: float | None
    next_due: float = 0.0


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def _i32(x: float) -> int:
    return max(-(2**31), min(2**31 - 1, int(round(x))))


class LineOut(Protocol):
    """Where the state lines go: a text stream (``write`` and ``flush``)."""

    def write(self, text: str, /) -> int: ...

    def flush(self) -> None: ...


class Emulator:
    """One emulated vehicle on one pymavlink connection (see the module docstring)."""

    def __init__(self, flavour: Flavour, url: str, *, system_id: int = 1,
                 home: Home | None = None, rate_hz: float = 50.0,
                 guided_timeout_s: float | None = None, state_interval_s: float = 0.1,
                 state_out: LineOut | None = None, takeoff_speed: float | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 signing_key_file: str | None = None) -> None:
        if not 1 <= system_id <= 255:
            raise ValueError(f"system id must be 1..255, got {system_id}")
        if not rate_hz > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate_hz}")
        self.flavour = flavour
        self.url = url
        self.system_id = system_id
        self.home = home or Home()
        self.rate_hz = rate_hz
        self.state_interval_s = state_interval_s
        self._state_out = state_out
        self._clock = clock
        self._t0 = clock()
        self.vehicle = Vehicle(flavour, home=self.home,
                               config=VehicleConfig(guided_timeout_s=guided_timeout_s,
                                                    takeoff_speed=takeoff_speed))
        self.conn: Any = mavutil.mavlink_connection(url, source_system=system_id,
                                                    source_component=mav.MAV_COMP_ID_AUTOPILOT1,
                                                    dialect=DIALECT)
        if signing_key_file:
            setup_signing(self.conn, signing_key_file)
        self.mav: Any = self.conn.mav
        self._bind_loopback_udpout(url)
        self.streams = {mid: _Stream(iv) for mid, iv in DEFAULT_INTERVALS_S.items()}
        self._next_state = 0.0
        self.received = 0
        self.ignored = 0

    def _bind_loopback_udpout(self, url: str) -> None:
        """A ``udpout`` to a loopback host: bind the socket to 127.0.0.1 (not 0.0.0.0)."""
        if not url.startswith("udpout:"):
            return
        host = url[len("udpout:"):].rsplit(":", 1)[0]
        if host == "localhost" or host.startswith("127."):
            self.conn.port.bind(("127.0.0.1", 0))

    # --- clock --------------------------------------------------------------------------
    def now(self) -> float:
        """Seconds since the emulator was created (monotonic)."""
        return self._clock() - self._t0

    def time_boot_ms(self, now: float | None = None) -> int:
        """MAVLink time_boot_ms: ms since the emulator was created, wrapped to 32 bits."""
        return int((self.now() if now is None else now) * 1000.0) & 0xFFFFFFFF

    # --- loop ---------------------------------------------------------------------------
    def run(self, should_stop: Callable[[], bool]) -> None:
        """Run until ``should_stop()`` is true (checked at least once per tick)."""
        period = 1.0 / self.rate_hz
        next_tick = self.now()
        # binds a udpout socket: "ready" knows it
        self.send_message(mav.MAVLINK_MSG_ID_HEARTBEAT, next_tick)
        heartbeat = self.streams[mav.MAVLINK_MSG_ID_HEARTBEAT]
        if heartbeat.interval_s is not None:
            heartbeat.next_due = next_tick + heartbeat.interval_s
        self._announce_ready()
        self.tick(next_tick)
        next_tick += period
        while not should_stop():
            wait = next_tick - self.now()
            if wait > 0:
                self.conn.select(min(wait, 0.1))
            self.poll()
            now = self.now()
            if now >= next_tick:
                self.tick(now)
                next_tick += period
                if next_tick <= now:
                    next_tick = now + period

    def poll(self, max_messages: int = 1000) -> int:
        """Handle the messages waiting on the connection; returns how many were handled."""
        handled = 0
        for _ in range(max_messages):
            try:
                msg = self.conn.recv_msg()
            except OSError as exc:
                _log.warning("receive failed: %s", exc)
                break
            if msg is None:
                if not self.conn.select(0):
                    break
                continue
            handled += 1
            try:
                self.handle(msg, self.now())
            except Exception:  # a message must never stop the vehicle
                _log.exception("error handling %s", msg.get_type())
        return handled

    def tick(self, now: float) -> None:
        """Integrate to ``now``, then send STATUSTEXTs, due streams and the state line."""
        self.vehicle.advance(now)
        self._flush_statustext()
        for mid, stream in self.streams.items():
            if stream.interval_s is None or now < stream.next_due:
                continue
            self.send_message(mid, now)
            stream.next_due += stream.interval_s
            if stream.next_due <= now:
                stream.next_due = now + stream.interval_s
        if self._state_out is not None and self.state_interval_s > 0 and now >= self._next_state:
            self._next_state = max(self._next_state + self.state_interval_s, now)
            self._write_line(self.state(now))

    def close(self) -> None:
        """Close the connection."""
        with contextlib.suppress(OSError):
            self.conn.close()

    # --- state --------------------------------------------------------------------------
    def state(self, now: float | None = None) -> dict[str, Any]:
        """The vehicle's snapshot plus time_boot_ms and its global position."""
        now = self.now() if now is None else now
        snap = self.vehicle.snapshot()
        x, y, z = self.vehicle.position
        lat, lon, alt = ned_to_global(self.home, x, y, z)
        snap.update(time_boot_ms=self.time_boot_ms(now), lat=round(lat, 8), lon=round(lon, 8),
                    alt=round(alt, 4))
        return snap

    def local_address(self) -> str | None:
        """HOST:PORT of the connection's socket, when it is a bound socket."""
        sock = getattr(self.conn, "port", None)
        try:
            host, port = sock.getsockname()[:2]  # type: ignore[union-attr]
        except (AttributeError, OSError, TypeError, ValueError):
            return None
        return f"{host}:{port}" if port else None

    def _announce_ready(self) -> None:
        if self._state_out is not None:
            self._write_line({"event": "ready", "local": self.local_address(), "url": self.url,
                              "pid": os.getpid(), "flavour": self.flavour.name,
                              "system_id": self.system_id})

    def _write_line(self, obj: dict[str, Any]) -> None:
        out = self._state_out
        if out is None:
            return
        try:
            out.write(json.dumps(obj) + "\n")
            out.flush()
        except (OSError, ValueError):  # the reader went away: keep flying, stop writing
            self._state_out = None

    # --- receiving ----------------------------------------------------------------------
    def _for_us(self, msg: Any, component: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.system_id):
            return False
        return not component or getattr(msg, "target_component", 0) in (
            0, mav.MAV_COMP_ID_AUTOPILOT1)

    def handle(self, msg: Any, now: float) -> None:
        """Act on one received message at time ``now``."""
        self.received += 1
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg):
                self.ignored += 1
                return
            if kind == "COMMAND_LONG":
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                          msg.param6, msg.param7)
            else:
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                          float(msg.y), msg.z)
            result, follow_up = self.command(msg.command, params, now)
            self.mav.command_ack_send(msg.command, int(result), 0, 0, msg.get_srcSystem(),
                                      msg.get_srcComponent())
            if follow_up is not None:
                follow_up()
        elif kind == "SET_MODE":
            if not self._for_us(msg, component=False):
                self.ignored += 1
                return
            if not msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = Result.UNSUPPORTED
            else:
                custom = self.flavour.normalise_custom_mode(int(msg.custom_mode))
                result = self.vehicle.set_mode(now, custom)
            self.mav.command_ack_send(self.flavour.set_mode_ack_command, int(result), 0, 0,
                                      msg.get_srcSystem(), msg.get_srcComponent())
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if not self._for_us(msg):
                self.ignored += 1
                return
            self.vehicle.setpoint(now, msg.coordinate_frame, msg.type_mask,
                                  (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        else:
            self.ignored += 1
        self._flush_statustext()

    def command(self, command: int, p: tuple[float, ...],
                now: float) -> tuple[Result, Callable[[], None] | None]:
        """A COMMAND_LONG/INT's result and what to send after its ACK (or None)."""
        v = self.vehicle
        if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return v.arm_disarm(now, True, p[1]), None
            if p[0] == 0.0:
                return v.arm_disarm(now, False, p[1]), None
            return Result.UNSUPPORTED, None
        if command == mav.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return Result.UNSUPPORTED, None
            custom = self.flavour.custom_mode_from_command(p[0], p[1], p[2])
            if custom is None:
                return Result.DENIED, None
            return v.set_mode(now, custom), None
        if command == mav.MAV_CMD_NAV_TAKEOFF:
            return v.takeoff(now, p[6]), None
        if command == mav.MAV_CMD_NAV_LAND:
            return v.land(now), None
        if command == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v.return_to_launch(now), None
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1], now), None
        if command == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            stream = self.streams.get(mid)
            if stream is None:
                return Result.DENIED, None
            interval_us = -1 if stream.interval_s is None else int(round(stream.interval_s * 1e6))
            return Result.ACCEPTED, lambda: self.mav.message_interval_send(mid, interval_us)
        if command == mav.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in self.streams and mid != mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                return Result.DENIED, None
            return Result.ACCEPTED, lambda: self.send_message(mid, self.now())
        if command == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if p[0] != 1.0:
                return Result.DENIED, None
            return Result.ACCEPTED, lambda: self.send_message(
                mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, self.now())
        return Result.UNSUPPORTED, None

    def _set_interval(self, msg_id: float, interval_us: float, now: float) -> Result:
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return Result.DENIED
        stream = self.streams.get(int(msg_id))
        if stream is None:
            return Result.DENIED
        if interval_us == -1:
            stream.interval_s = None
        elif interval_us == 0:
            stream.interval_s = DEFAULT_INTERVALS_S[int(msg_id)]
        elif interval_us > 0:
            stream.interval_s = interval_us / 1e6
        else:
            return Result.DENIED
        stream.next_due = now
        return Result.ACCEPTED

    # --- sending ------------------------------------------------------------------------
    def _flush_statustext(self) -> None:
        for st in self.vehicle.drain_messages():
            _log.info("STATUSTEXT %d %s", st.severity, st.text)
            self.mav.statustext_send(st.severity, st.text.encode("ascii", "replace")[:50])

    def send_message(self, msg_id: int, now: float) -> None:
        """Send one message of the given id with the current state."""
        v = self.vehicle
        out = self.mav
        ms = self.time_boot_ms(now)
        x, y, z = v.position
        vx, vy, vz = v.velocity
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            out.heartbeat_send(mav.MAV_TYPE_QUADROTOR, self.flavour.autopilot, v.base_mode,
                               v.custom_mode, v.system_status)
        elif msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            out.sys_status_send(_SENSORS, _SENSORS, _SENSORS, 100, 12600, -1, -1, 0, 0, 0, 0,
                                0, 0)
        elif msg_id == mav.MAVLINK_MSG_ID_ATTITUDE:
            out.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        elif msg_id == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            out.local_position_ned_send(ms, x, y, z, vx, vy, vz)
        elif msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = ned_to_global(self.home, x, y, z)
            out.global_position_int_send(ms, _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1e3),
                                         _i32(-z * 1e3), _i16(vx * 100), _i16(vy * 100),
                                         _i16(vz * 100), 0)
        elif msg_id == mav.MAVLINK_MSG_ID_HOME_POSITION:
            h = self.home
            out.home_position_send(_i32(h.lat_deg * 1e7), _i32(h.lon_deg * 1e7),
                                   _i32(h.alt_m * 1e3), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                   0.0, 0.0, 0.0, int(now * 1e6))
        elif msg_id == mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            h = self.home
            out.gps_global_origin_send(_i32(h.lat_deg * 1e7), _i32(h.lon_deg * 1e7),
                                       _i32(h.alt_m * 1e3), int(now * 1e6))
        elif msg_id == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            out.extended_sys_state_send(0, v.landed_state)
        elif msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            out.autopilot_version_send(_CAPABILITIES, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0,
                                       0, self.system_id)
        else:
            raise ValueError(f"no sender for message id {msg_id}")
