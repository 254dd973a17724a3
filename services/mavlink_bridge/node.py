"""The MAVLink bridge's logic, without I/O: setpoints, mode handling, safety, status.

`BridgeNode` is fed what arrives (vehicle HEARTBEAT, COMMAND_ACK, positions, attitude, the
master's VelocityCommand, the operator's VehicleCommand) with the local monotonic time, and
`tick(t)`, called at `setpoint_hz` (>= 20 Hz), returns the velocity setpoint to stream and the
commands to send. The service (service.py) does the MAVLink and Zenoh I/O.

Rules (docs/mavlink.md):

- Setpoints are streamed all the time, engaged or not (PX4 only enters OFFBOARD on a live
  stream): SET_POSITION_TARGET_LOCAL_NED, velocity only, in MAV_FRAME_LOCAL_NED. Horizontal:
  the master's v_s (world ENU, m/s, clamped to `max_speed_mps`) while its command is fresh,
  i.e. received less than `command_timeout_s` (0.5 s) ago; else zero (still streamed: the
  vehicle stops and stays put). Vertical: the flight height held by a proportional law,
  vz_up = clamp(k (h_ref - h), +-`max_climb_mps`), h from LOCAL_POSITION_NED; 0 until a
  position is known. On the ground (below `airborne_m`, 1 m) the setpoint is zero: the
  bridge never lifts a vehicle off, only an operator TAKEOFF does, and it does not drag one
  along the ground either. The conversion to NED is frames.enu_ned.
- Nothing is armed, taken off or switched on the bridge's own initiative: only an operator
  VehicleCommand does. ENGAGE asks for the autopilot's engaged mode (PX4 OFFBOARD, ArduPilot
  GUIDED); PX4 is asked only once setpoints have streamed for `offboard_stream_s` (1 s), then
  again every `engage_retry_s` until the heartbeat shows the mode, a COMMAND_ACK refuses it,
  or `engage_tries` are spent. A vehicle that leaves the engaged mode (the pilot took over, the
  autopilot fell back to hold) is not re-engaged: that takes a new ENGAGE.
- No vehicle heartbeat for `heartbeat_timeout_s` (3 s): lost (reported; the service reopens
  the link); the next heartbeat counts a reconnection, and the service asks for its telemetry
  again. Mode changes and every COMMAND_ACK become events (logged and published).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from activeteleop.protocol import frames
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.mavlink_bridge import autopilots as ap
from activeteleop.services.mavlink_bridge.mavlink import enum_name, mav

#: COMMAND_ACK results after which the vehicle will not change its mind.
_FINAL_REFUSALS = (mav.MAV_RESULT_DENIED, mav.MAV_RESULT_UNSUPPORTED, mav.MAV_RESULT_FAILED)


@dataclass(frozen=True)
class BridgeConfig:
    flight_height_m: float = 32.0
    command_timeout_s: float = 0.5
    max_speed_mps: float = 5.0
    altitude_gain_per_s: float = 0.8
    max_climb_mps: float = 1.5
    offboard_stream_s: float = 1.0
    engage_retry_s: float = 1.0
    engage_tries: int = 5
    heartbeat_timeout_s: float = 3.0
    setpoint_hz: float = 30.0
    airborne_m: float = 1.0
    max_takeoff_altitude_m: float = 50.0
    #: 0: off (one host). Else the ground link is fresh while a master command came within
    #: this time: operator actions need it, and an engaged vehicle without it is put in HOLD
    #: (the link's loss), not re-engaged when the link comes back.
    ground_link_timeout_s: float = 0.0

    def __post_init__(self) -> None:
        if self.setpoint_hz < 20:
            raise ValueError(f"setpoint_hz must be >= 20 (offboard streams), got "
                             f"{self.setpoint_hz}")
        for name in ("command_timeout_s", "heartbeat_timeout_s", "max_speed_mps",
                     "max_climb_mps", "altitude_gain_per_s", "engage_retry_s",
                     "max_takeoff_altitude_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.ground_link_timeout_s >= 0:
            raise ValueError(f"ground_link_timeout_s must be >= 0, got "
                             f"{self.ground_link_timeout_s}")
        if self.flight_height_m > self.max_takeoff_altitude_m:
            raise ValueError(f"flight_height_m {self.flight_height_m} is above "
                             f"max_takeoff_altitude_m {self.max_takeoff_altitude_m}")


class SourceLock:
    """The one vehicle the bridge listens to: the (system, component) of the first HEARTBEAT
    that names PX4 or ArduPilot (of `target_system`, when one is set). Every message from
    another (system, component) is refused and counted by source, so that a second sender on
    the link (a spoofer on a listening UDP port, another vehicle, a ground station) cannot
    become the vehicle's telemetry."""

    def __init__(self, target_system: int = 0) -> None:
        self.target_system = target_system
        self.vehicle: tuple[int, int] | None = None
        self.ignored: dict[tuple[int, int], int] = {}

    def accept(self, source: tuple[int, int], heartbeat_autopilot: int | None = None) -> bool:
        """Whether a message from source counts; heartbeat_autopilot: the autopilot field of
        a HEARTBEAT (None for other messages). The first acceptable heartbeat locks."""
        if (self.vehicle is None and heartbeat_autopilot is not None
                and self.target_system in (0, source[0])
                and ap.flavour(heartbeat_autopilot) is not None):
            self.vehicle = source
        if source == self.vehicle:
            return True
        self.ignored[source] = self.ignored.get(source, 0) + 1
        return False


@dataclass
class Tick:
    """What to send now: the velocity setpoint (NED, m/s) and commands."""

    velocity_ned: np.ndarray
    commands: list[ap.Command] = field(default_factory=list)


ACTION_NAMES = {v.number: v.name.removeprefix("VEHICLE_ACTION_")
                for v in pb.VehicleAction.DESCRIPTOR.values}


class BridgeNode:
    """See the module doc. Times are local monotonic seconds."""

    def __init__(self, config: BridgeConfig | None = None) -> None:
        self.config = config or BridgeConfig()
        self.autopilot: str | None = None
        self.armed = False
        self.mode = ""
        self.last_heartbeat: float | None = None
        self.connected = False
        self.reconnections = 0
        self.altitude_m: float | None = None
        self.home_amsl_m: float | None = None
        self.attitude = (0.0, 0.0, 0.0)
        self.last_ack: tuple[int, str] = (0, "")
        self.events: list[str] = []
        self.event = ""
        self._command: tuple[np.ndarray, float] | None = None   # v_s ENU xy, receipt time
        self._stream_since: float | None = None
        self._last_tick: float | None = None
        self._engage: dict | None = None                        # pending ENGAGE
        self._held_for_link = False
        self.lost_reported = False

    # ---- inputs ---------------------------------------------------------------------------

    def _say(self, text: str) -> None:
        self.events.append(text)
        self.event = text

    def take_events(self) -> list[str]:
        out, self.events = self.events, []
        return out

    def on_heartbeat(self, t: float, autopilot: int, base_mode: int, custom_mode: int) -> None:
        flav = ap.flavour(autopilot)
        if flav is None:
            return
        if self.autopilot != flav:
            self._say(f"vehicle is {flav}")
            self.autopilot = flav
        if not self.connected:
            if self.lost_reported:
                self.reconnections += 1
                self._say(f"heartbeat back (reconnection {self.reconnections})")
            self.connected = True
            self.lost_reported = False
        self.last_heartbeat = t
        armed = bool(base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        mode = ap.mode_name(flav, custom_mode)
        if mode != self.mode:
            self._say(f"mode {self.mode or '?'} -> {mode}")
            if self._engage is not None and mode == ap.ENGAGED_MODE[flav]:
                self._engage = None
            elif (self.mode == ap.ENGAGED_MODE.get(flav) and self._engage is None):
                self._say(f"left {self.mode}: not re-engaged (a new ENGAGE is needed)")
            self.mode = mode
        if armed != self.armed:
            self._say("armed" if armed else "disarmed")
            self.armed = armed

    def on_ack(self, command: int, result: int) -> None:
        name = enum_name("MAV_RESULT", result)
        self.last_ack = (int(command), name)
        self._say(f"COMMAND_ACK {enum_name('MAV_CMD', command)}: {name}")
        if (self._engage is not None and int(command) == mav.MAV_CMD_DO_SET_MODE
                and int(result) in _FINAL_REFUSALS):
            self._say(f"engage refused ({name})")
            self._engage = None

    def on_local_position(self, position_ned: np.ndarray) -> None:
        self.altitude_m = float(-position_ned[2])

    def on_global_position(self, alt_amsl_m: float, relative_alt_m: float) -> None:
        self.home_amsl_m = float(alt_amsl_m - relative_alt_m)

    def on_attitude(self, roll: float, pitch: float, yaw: float) -> None:
        self.attitude = (float(roll), float(pitch), float(yaw))

    def on_master_command(self, t: float, v_s_enu: np.ndarray) -> None:
        """The master's v_s (world ENU, the flight plane), received at local time t."""
        self._command = (np.asarray(v_s_enu, dtype=float)[:2].copy(), t)

    def ground_link_fresh(self, t: float) -> bool:
        timeout = self.config.ground_link_timeout_s
        return timeout == 0 or self.command_age(t) <= timeout

    def on_operator(self, t: float, action: int, takeoff_altitude_m: float = 0.0,
                    clock_refusal: str | None = None) -> list[ap.Command]:
        """An operator VehicleCommand: the commands to send now (ENGAGE may wait).
        `clock_refusal`: why the clocks do not allow an ENGAGE now (clock_sync), or None."""
        name = ACTION_NAMES.get(int(action), str(action))
        if self.autopilot is None:
            self._say(f"{name} refused: no vehicle heartbeat yet")
            return []
        if not self.ground_link_fresh(t):
            age = self.command_age(t)
            since = "ever" if math.isinf(age) else f"{age:.1f} s"
            self._say(f"{name} refused: no fresh link to the ground (no master command for "
                      f"{since}, ground_link_timeout_s {self.config.ground_link_timeout_s:g})")
            return []
        if action == pb.VEHICLE_ACTION_ENGAGE and clock_refusal is not None:
            self._say(f"ENGAGE refused: {clock_refusal}")
            return []
        flav = self.autopilot
        self._say(f"operator: {name}")
        if action == pb.VEHICLE_ACTION_ARM:
            return [ap.arm(True)]
        if action == pb.VEHICLE_ACTION_DISARM:
            return [ap.arm(False)]
        if action == pb.VEHICLE_ACTION_TAKEOFF:
            alt = takeoff_altitude_m or self.config.flight_height_m
            if alt > self.config.max_takeoff_altitude_m:
                self._say(f"TAKEOFF refused: {alt:g} m is above the cap of "
                          f"{self.config.max_takeoff_altitude_m:g} m (max_takeoff_altitude_m)")
                return []
            return [ap.takeoff(flav, alt, self.home_amsl_m)]
        if action == pb.VEHICLE_ACTION_HOLD:
            self._engage = None
            return [ap.set_mode(flav, ap.HOLD_MODE[flav])]
        if action == pb.VEHICLE_ACTION_LAND:
            self._engage = None
            return [ap.land(flav)]
        if action == pb.VEHICLE_ACTION_ENGAGE:
            self._held_for_link = False
            self._engage = {"tries": 0, "next": t}
            return self._engage_step(t)
        return []

    # ---- the periodic step ----------------------------------------------------------------

    def command_age(self, t: float) -> float:
        return math.inf if self._command is None else t - self._command[1]

    def streaming_s(self, t: float) -> float:
        return 0.0 if self._stream_since is None else t - self._stream_since

    def setpoint_enu(self, t: float) -> np.ndarray:
        """The velocity to stream now, world ENU (see the module doc)."""
        c = self.config
        v = np.zeros(3)
        if self.altitude_m is None or self.altitude_m < c.airborne_m:
            return v
        if self._command is not None and self.command_age(t) < c.command_timeout_s:
            xy = self._command[0]
            speed = float(np.hypot(*xy))
            v[:2] = xy if speed <= c.max_speed_mps else xy * (c.max_speed_mps / speed)
        v[2] = float(np.clip(c.altitude_gain_per_s * (c.flight_height_m - self.altitude_m),
                             -c.max_climb_mps, c.max_climb_mps))
        return v

    def _engage_step(self, t: float) -> list[ap.Command]:
        e, c, flav = self._engage, self.config, self.autopilot
        if e is None or flav is None or t < e["next"]:
            return []
        if flav == ap.PX4 and self.streaming_s(t) < c.offboard_stream_s:
            self.event = f"engage: waiting for {c.offboard_stream_s:g} s of setpoints"
            return []
        if e["tries"] >= c.engage_tries:
            self._say(f"engage gave up after {e['tries']} tries (mode {self.mode})")
            self._engage = None
            return []
        e["tries"] += 1
        e["next"] = t + c.engage_retry_s
        return [ap.set_mode(flav, ap.ENGAGED_MODE[flav])]

    def tick(self, t: float) -> Tick:
        """Call at setpoint_hz: the setpoint (NED) and the commands due. The service streams
        the setpoint once a vehicle is known (its first heartbeat); the stream is timed from
        the first tick after that."""
        c = self.config
        if self.autopilot is None:        # no vehicle yet: the service sends nothing
            self._stream_since = self._last_tick = None
        else:
            gap = math.inf if self._last_tick is None else t - self._last_tick
            if gap > 3.0 / c.setpoint_hz:     # the stream paused (or starts): count again
                self._stream_since = t
            self._last_tick = t
        if (self.connected and self.last_heartbeat is not None
                and t - self.last_heartbeat > c.heartbeat_timeout_s):
            self.connected = False
            self.lost_reported = True
            self._say(f"vehicle heartbeat lost ({t - self.last_heartbeat:.1f} s)")
        commands = self._engage_step(t)
        if self.engaged and not self.ground_link_fresh(t) and not self._held_for_link:
            self._held_for_link = True
            self._engage = None
            self._say(f"link to the ground lost (no master command for "
                      f"{self.command_age(t):.1f} s): HOLD; a new ENGAGE is needed")
            commands = [*commands, ap.set_mode(self.autopilot, ap.HOLD_MODE[self.autopilot])]
        return Tick(frames.enu_ned(self.setpoint_enu(t)), commands)

    @property
    def engaged(self) -> bool:
        return self.autopilot is not None and self.mode == ap.ENGAGED_MODE[self.autopilot]

    def status(self, t: float) -> dict:
        """The fields of a VehicleStatus."""
        roll, pitch, yaw = self.attitude
        return dict(
            autopilot=self.autopilot or "", connected=self.connected, armed=self.armed,
            mode=self.mode,
            heartbeat_age_s=-1.0 if self.last_heartbeat is None else t - self.last_heartbeat,
            command_fresh=self.command_age(t) < self.config.command_timeout_s,
            streaming_s=self.streaming_s(t), last_ack_command=self.last_ack[0],
            last_ack_result=self.last_ack[1], event=self.event[:200],
            roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, reconnections=self.reconnections)
