"""The emulated vehicle: state, modes, command rules and the integration of its motion.

Pure: no I/O, no clock of its own, no pymavlink. Every input carries the time ``t`` (s, any
monotonic origin) at which it arrived; each input first integrates the vehicle up to ``t``
(`Vehicle.advance`), so timeouts are judged at the right time whatever the caller's tick rate.
The flavour (`flavours.PX4`, `flavours.ARDUPILOT`) supplies the mode table and the rules; the
module docstring of `flavours` states them. Results are `Result` values, numerically the
MAV_RESULT codes (ACCEPTED 0, TEMPORARILY_REJECTED 1, DENIED 2, UNSUPPORTED 3).

Frames and state
----------------
Local NED with its origin at the home point on the ground: x north, y east, z down (m), the
ground is z = 0. Velocity in NED (m/s). The attitude is not modelled: the vehicle is level
with yaw 0 (north) always, so MAV_FRAME_BODY_NED velocities equal LOCAL_NED ones.

Motion (`VehicleConfig`, per integration step of at most ``max_step_s`` = 0.02 s)
---------------------------------------------------------------------------------
- A commanded velocity v_cmd comes from the mode (below), limited to ``max_speed_xy``
  (10 m/s, horizontal norm), ``max_speed_up`` (3 m/s) and ``max_speed_down`` (1.5 m/s).
- First-order response toward it: dv/dt = (v_cmd - v) / ``tau_s`` (0.3 s), the acceleration
  norm limited to ``max_accel`` (4 m/s^2); explicit Euler: v += a dt, then p += v dt.
- Ground: p_z >= 0 puts the vehicle on the ground (p_z = 0, v = 0, landed). On the ground and
  not commanded upward it stays put (v = 0). Disarmed it is on the ground, still.
- Position targets become velocities with a proportional gain ``hold_gain`` (1.0 1/s):
  v_cmd = gain * (target - p) (+ a velocity feed-forward for a setpoint carrying both).
- Hold ("hold" modes, a stopped external mode): the hold point is the stopping point
  p + v * tau_s when the hold starts (where the first-order response would stop; on the ground
  the current position), held with the same gain.
- Takeoff: climb at the flavour's takeoff speed toward the target altitude (gain 1.0 near it,
  horizontal position held), complete within `flavours.TAKEOFF_DONE_M` (0.3 m) of it, then hold
  at the target altitude.
- Land: descend at the flavour's land speed, horizontal position held; after touchdown, disarm
  after the flavour's ``disarm_after_land_s``.
- RTL: toward home horizontally at `flavours.RTL_SPEED` (5 m/s, proportional within 5 m) at
  the current altitude; within 0.5 m of home, land.

SET_POSITION_TARGET_LOCAL_NED (`Vehicle.setpoint`)
--------------------------------------------------
- Frames: MAV_FRAME_LOCAL_NED (1) and MAV_FRAME_BODY_NED (8) (position in local NED, velocity
  in body axes = local with yaw 0), MAV_FRAME_LOCAL_OFFSET_NED (7) and MAV_FRAME_BODY_OFFSET_NED
  (9) (position relative to the current one). Other frames are ignored (not even counted).
- type_mask (POSITION_TARGET_TYPEMASK): bits 0-2 ignore x, y, z; bits 3-5 ignore vx, vy, vz;
  bits 6-8 ignore the acceleration (never used: accelerations are not modelled); bit 9
  FORCE_SET, bits 10-11 yaw and yaw rate: ignored (yaw stays 0). Per axis: the velocity if its
  bit is clear, plus gain * (position - p) if the position bit is clear; an axis with neither
  gets velocity 0. A NaN or infinite field counts as ignored. The velocity-only mask is
  0b110111000111 = 3527 (0x0DC7).
- PX4: counted for the OFFBOARD stream rule in any mode; flown in OFFBOARD (armed).
  ArduPilot: flown in GUIDED when armed and in the air, ignored otherwise (also during a GUIDED
  takeoff).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum

from activeteleop.services.mavlink_bridge.mavlink import (
    mav,
)
from activeteleop.tools.mavlink_emulator.flavours import (
    FORCE_ARM_MAGIC,
    FORCE_DISARM_MAGIC,
    OFFBOARD_MIN_SETPOINTS,
    OFFBOARD_WINDOW_S,
    RTL_SPEED,
    TAKEOFF_DONE_M,
    Behaviour,
    Flavour,
    Mode,
)

#: Earth radius for the flat-earth conversion (WGS-84 equatorial radius, m).
EARTH_RADIUS_M = 6_378_137.0

# MAV_FRAME values accepted by `Vehicle.setpoint`.
_OFFSET_FRAMES = (mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
SUPPORTED_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
                    mav.MAV_FRAME_BODY_OFFSET_NED)


# MAV_LANDED_STATE and MAV_STATE values.

# MAV_SEVERITY values for STATUSTEXT.

_RTL_LAND_RADIUS_M = 0.5


class Result(IntEnum):
    """A command's outcome, numerically MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT the vehicle wants to send (severity is MAV_SEVERITY)."""

    severity: int
    text: str


@dataclass(frozen=True)
class Home:
    """The home point: the local NED origin on the ground (degrees, degrees, m AMSL)."""

    lat_deg: float = 44.6
    lon_deg: float = 10.9
    alt_m: float = 50.0


def ned_to_global(home: Home, north: float, east: float, down: float) -> tuple[float, float,
                                                                               float]:
    """(lat deg, lon deg, alt m AMSL) of a local NED point, flat-earth about ``home``.

    lat = lat0 + deg(n / R), lon = lon0 + deg(e / (R cos lat0)), alt = alt0 - d with R the
    WGS-84 equatorial radius: errors of centimetres within a few kilometres of home.
    """
    lat = home.lat_deg + math.degrees(north / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(
        home.lat_deg))))
    return lat, lon, home.alt_m - down


@dataclass(frozen=True)
class VehicleConfig:
    """Motion constants (see the module docstring); ``guided_timeout_s`` None: the flavour's."""

    tau_s: float = 0.3
    max_accel: float = 4.0
    max_speed_xy: float = 10.0
    max_speed_up: float = 3.0
    max_speed_down: float = 1.5
    hold_gain: float = 1.0
    max_step_s: float = 0.02
    guided_timeout_s: float | None = None
    #: None: the flavour's takeoff speed; a faster one (tests: a 32 m takeoff in seconds)
    #: raises max_speed_up with it.
    takeoff_speed: float | None = None


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED as flown: per axis a position and/or a velocity."""

    t: float
    pos: tuple[float | None, float | None, float | None]
    vel: tuple[float | None, float | None, float | None]

    @property
    def uses_position(self) -> bool:
        """Whether any axis has a position target."""
        return any(p is not None for p in self.pos)

    @property
    def uses_velocity(self) -> bool:
        """Whether any axis has a velocity target."""
        return any(v is not None for v in self.vel)


def _finite_or_none(value: float, ignored: bool) -> float | None:
    if ignored or not math.isfinite(value):
        return None
    return float(value)


class Vehicle:
    """A quadrotor under one flavour's rules; drive it with inputs and `advance`."""

    def __init__(self, flavour: Flavour, *, home: Home | None = None,
                 config: VehicleConfig | None = None, t0: float = 0.0) -> None:
        self.flavour = flavour
        self.home = home or Home()
        self.config = config or VehicleConfig()
        self.setpoint_timeout_s = (self.config.guided_timeout_s
                                   if self.config.guided_timeout_s is not None
                                   and flavour.name == "ardupilot"
                                   else flavour.setpoint_timeout_s)
        self._t = t0
        self._mode: Mode = flavour.mode(flavour.initial_mode)
        self._armed = False
        self._pos = [0.0, 0.0, 0.0]
        self._vel = [0.0, 0.0, 0.0]
        self._landed = True
        self._hold = [0.0, 0.0, 0.0]
        self._takeoff_z: float | None = None
        self._setpoint: Setpoint | None = None
        self._stream: deque[float] = deque(maxlen=4096)
        self._last_setpoint_t: float | None = None
        self._first_setpoint_t: float | None = None   # the first ever received (tests)
        self._touchdown_t: float | None = None
        self._rtl_landing = False
        self._messages: list[StatusText] = []

    # --- read-only state ----------------------------------------------------------------
    @property
    def t(self) -> float:
        """The time the vehicle has been integrated to (s)."""
        return self._t

    @property
    def mode(self) -> Mode:
        """The current mode."""
        return self._mode

    @property
    def armed(self) -> bool:
        """Whether the motors are armed."""
        return self._armed

    @property
    def landed(self) -> bool:
        """Whether the vehicle is on the ground."""
        return self._landed

    @property
    def position(self) -> tuple[float, float, float]:
        """Local NED position (m)."""
        return (self._pos[0], self._pos[1], self._pos[2])

    @property
    def velocity(self) -> tuple[float, float, float]:
        """Local NED velocity (m/s)."""
        return (self._vel[0], self._vel[1], self._vel[2])

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the current mode."""
        return self._mode.custom_mode

    @property
    def base_mode(self) -> int:
        """HEARTBEAT.base_mode: CUSTOM_MODE_ENABLED, the mode's flags, SAFETY_ARMED if armed."""
        flags = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | self._mode.base_flags
        return flags | mav.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else flags

    @property
    def system_status(self) -> int:
        """HEARTBEAT.system_status: MAV_STATE_ACTIVE armed, MAV_STATE_STANDBY disarmed."""
        return mav.MAV_STATE_ACTIVE if self._armed else mav.MAV_STATE_STANDBY

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""
        if self._landed or not self._armed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self._takeoff_z is not None:
            return mav.MAV_LANDED_STATE_TAKEOFF
        b = self._mode.behaviour
        if b is Behaviour.LAND or (b is Behaviour.RTL and self._rtl_landing):
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def stream_present(self, t: float | None = None) -> bool:
        """PX4's OFFBOARD rule: >= 2 setpoints in the last 1.0 s, the newest <= 0.5 s old."""
        t = self._t if t is None else t
        while self._stream and self._stream[0] < t - OFFBOARD_WINDOW_S:
            self._stream.popleft()
        return (len(self._stream) >= OFFBOARD_MIN_SETPOINTS
                and self._last_setpoint_t is not None
                and t - self._last_setpoint_t <= self.flavour.setpoint_timeout_s)

    def drain_messages(self) -> list[StatusText]:
        """The STATUSTEXTs produced since the last call, oldest first."""
        out, self._messages = self._messages, []
        return out

    def snapshot(self) -> dict[str, object]:
        """The state as plain JSON-able values."""
        age = None if self._last_setpoint_t is None else self._t - self._last_setpoint_t
        return {
            "t": round(self._t, 4),
            "flavour": self.flavour.name,
            "mode": self._mode.name,
            "custom_mode": self._mode.custom_mode,
            "armed": self._armed,
            "landed": self._landed,
            "landed_state": self.landed_state,
            "pos": [round(v, 4) for v in self._pos],
            "vel": [round(v, 4) for v in self._vel],
            "setpoint_age": None if age is None else round(age, 4),
            "first_setpoint_t": self._first_setpoint_t,
        }

    # --- inputs ---------------------------------------------------------------------------
    def arm_disarm(self, t: float, arm: bool, param2: float = 0.0) -> Result:
        """MAV_CMD_COMPONENT_ARM_DISARM (param1 = 1 arm, 0 disarm; param2 the force magic)."""
        self.advance(t)
        magic = int(round(param2)) if math.isfinite(param2) else 0
        if arm:
            if self._armed:
                return Result.ACCEPTED
            if magic != FORCE_ARM_MAGIC:
                reason = self._arming_refusal(t)
                if reason is not None:
                    self._say(mav.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
                    return Result.DENIED
            self._armed = True
            self._touchdown_t = None
            self._hold = list(self._pos) if self._landed else self._stopping_point()
            self._say(mav.MAV_SEVERITY_INFO, "Armed")
            return Result.ACCEPTED
        if not self._armed:
            return Result.ACCEPTED
        if not self._landed and magic != FORCE_DISARM_MAGIC:
            self._say(mav.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return Result.DENIED
        self._disarm("Disarmed" if self._landed else "Disarmed in the air (forced)")
        return Result.ACCEPTED

    def set_mode(self, t: float, custom_mode: int) -> Result:
        """Switch to the mode with this custom_mode (DO_SET_MODE, SET_MODE)."""
        self.advance(t)
        mode = self.flavour.mode_by_custom(custom_mode)
        if mode is None:
            self._say(mav.MAV_SEVERITY_WARNING, f"Mode change denied: unknown mode {custom_mode}")
            return Result.DENIED
        if mode == self._mode:
            return Result.ACCEPTED
        if (mode.behaviour is Behaviour.EXTERNAL and self.flavour.stream_rule
                and not self.stream_present(t)):
            self._say(mav.MAV_SEVERITY_CRITICAL, f"{mode.name} rejected: no setpoint stream")
            return Result.TEMPORARILY_REJECTED
        self._enter(mode)
        return Result.ACCEPTED

    def takeoff(self, t: float, param7: float) -> Result:
        """MAV_CMD_NAV_TAKEOFF with param7 the altitude (PX4: AMSL; ArduPilot: above home)."""
        self.advance(t)
        f = self.flavour
        if f.takeoff_amsl:
            amsl = param7 if math.isfinite(param7) else self.home.alt_m + f.default_takeoff_alt_m
            rel = max(amsl - self.home.alt_m, f.default_takeoff_alt_m, -self._pos[2])
            assert f.takeoff_mode is not None
            if self._mode.name != f.takeoff_mode:
                self._enter(f.mode(f.takeoff_mode))
            self._takeoff_z = -rel
            self._say(mav.MAV_SEVERITY_INFO, f"Takeoff to {rel:.1f} m")
            return Result.ACCEPTED
        if self._mode.name != f.external_mode or not self._armed or not self._landed:
            self._say(mav.MAV_SEVERITY_CRITICAL,
                      f"Takeoff denied: needs {f.external_mode}, armed, on the ground")
            return Result.DENIED
        if not (math.isfinite(param7) and param7 > 0.0):
            self._say(mav.MAV_SEVERITY_CRITICAL, "Takeoff denied: bad altitude")
            return Result.DENIED
        self._takeoff_z = -float(param7)
        self._setpoint = None
        self._say(mav.MAV_SEVERITY_INFO, f"Takeoff to {param7:.1f} m")
        return Result.ACCEPTED

    def land(self, t: float) -> Result:
        """MAV_CMD_NAV_LAND: switch to the land mode."""
        self.advance(t)
        mode = self.flavour.mode(self.flavour.land_mode)
        if mode != self._mode:
            self._enter(mode)
        return Result.ACCEPTED

    def return_to_launch(self, t: float) -> Result:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: switch to the RTL mode."""
        self.advance(t)
        mode = self.flavour.mode(self.flavour.rtl_mode)
        if mode != self._mode:
            self._enter(mode)
        return Result.ACCEPTED

    def setpoint(self, t: float, frame: int, type_mask: int, pos: tuple[float, float, float],
                 vel: tuple[float, float, float]) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED; True when the vehicle is flying it now."""
        self.advance(t)
        if frame not in SUPPORTED_FRAMES:
            return False
        base = self._pos if frame in _OFFSET_FRAMES else (0.0, 0.0, 0.0)
        p: list[float | None] = []
        for i in range(3):
            ignored = type_mask & (mav.POSITION_TARGET_TYPEMASK_X_IGNORE << i)
            q = _finite_or_none(pos[i], bool(ignored))
            p.append(None if q is None else base[i] + q)
        vx_ignore = mav.POSITION_TARGET_TYPEMASK_VX_IGNORE
        v = [_finite_or_none(vel[i], bool(type_mask & (vx_ignore << i))) for i in range(3)]
        sp = Setpoint(t, (p[0], p[1], p[2]), (v[0], v[1], v[2]))
        if self._first_setpoint_t is None:
            self._first_setpoint_t = round(t, 4)
        f = self.flavour
        if f.count_setpoints_any_mode:
            self._stream.append(t)
            self._last_setpoint_t = t
            self._setpoint = sp
            return self._armed and self._mode.behaviour is Behaviour.EXTERNAL
        if (self._mode.behaviour is not Behaviour.EXTERNAL or not self._armed
                or (self._landed and not f.external_from_ground)
                or self._takeoff_z is not None):
            return False
        self._last_setpoint_t = t
        self._setpoint = sp
        return True

    # --- integration ------------------------------------------------------------------------
    def advance(self, t: float) -> None:
        """Integrate up to time ``t`` in steps of at most ``max_step_s`` (no-op if t <= now)."""
        span = t - self._t
        if span <= 0.0:
            return
        n = max(1, min(100_000, math.ceil(span / self.config.max_step_s - 1e-9)))
        dt = span / n
        start = self._t
        for i in range(1, n + 1):
            self._step(dt, start + i * dt)
        self._t = t

    def _step(self, dt: float, t: float) -> None:
        self._check_timeouts(t)
        if not self._armed:
            self._pos[2] = 0.0
            self._vel = [0.0, 0.0, 0.0]
            self._landed = True
            return
        cmd = self._limit(self._command())
        if self._landed and cmd[2] >= 0.0:
            self._vel = [0.0, 0.0, 0.0]
        else:
            c = self.config
            acc = [(cmd[i] - self._vel[i]) / c.tau_s for i in range(3)]
            norm = math.sqrt(sum(a * a for a in acc))
            if norm > c.max_accel:
                acc = [a * c.max_accel / norm for a in acc]
            self._vel = self._limit([self._vel[i] + acc[i] * dt for i in range(3)])
            self._pos = [self._pos[i] + self._vel[i] * dt for i in range(3)]
            if self._pos[2] >= 0.0:
                self._pos[2] = 0.0
                self._vel = [0.0, 0.0, 0.0]
                self._landed = True
            else:
                self._landed = False
        self._after_step(t)

    def _check_timeouts(self, t: float) -> None:
        f = self.flavour
        if self._mode.behaviour is not Behaviour.EXTERNAL:
            return
        if f.external_loss_to_hold:
            if self._last_setpoint_t is None or t - self._last_setpoint_t > f.setpoint_timeout_s:
                self._say(mav.MAV_SEVERITY_WARNING,
                          f"Failsafe: {self._mode.name} setpoints lost, hold")
                self._enter(f.mode(f.hold_mode))
            return
        sp = self._setpoint
        if (sp is not None and sp.uses_velocity
                and (f.position_setpoints_time_out or not sp.uses_position)
                and t - sp.t > self.setpoint_timeout_s):
            self._setpoint = None
            self._hold = self._stopping_point()
            self._say(mav.MAV_SEVERITY_INFO,
                      f"{self._mode.name}: velocity setpoint timed out, stop")

    def _after_step(self, t: float) -> None:
        if self._takeoff_z is not None and not self._landed and abs(
                self._pos[2] - self._takeoff_z) <= TAKEOFF_DONE_M:
            target = [self._pos[0], self._pos[1], self._takeoff_z]
            self._takeoff_z = None
            self._say(mav.MAV_SEVERITY_INFO, "Takeoff complete")
            after = self.flavour.after_takeoff_mode
            if after is not None and after != self._mode.name:
                self._enter(self.flavour.mode(after))
            self._hold = target
        b = self._mode.behaviour
        landing = b is Behaviour.LAND or (b is Behaviour.RTL and self._rtl_landing)
        if not (landing and self._landed):
            self._touchdown_t = None
            return
        if self._touchdown_t is None:
            self._touchdown_t = t
            self._say(mav.MAV_SEVERITY_INFO, "Landed")
        elif t - self._touchdown_t >= self.flavour.disarm_after_land_s:
            self._disarm("Disarmed after landing")

    def _command(self) -> list[float]:
        """The commanded NED velocity of the current behaviour."""
        g = self.config.hold_gain
        p = self._pos
        b = self._mode.behaviour
        if self._takeoff_z is not None and b in (Behaviour.TAKEOFF, Behaviour.EXTERNAL):
            s = self.config.takeoff_speed or self.flavour.takeoff_speed
            vz = max(-s, min(s, g * (self._takeoff_z - p[2])))
            return [g * (self._hold[0] - p[0]), g * (self._hold[1] - p[1]), vz]
        if b is Behaviour.EXTERNAL and self._setpoint is not None:
            sp = self._setpoint
            if self._landed and not self.flavour.external_from_ground:
                return [0.0, 0.0, 0.0]
            out = []
            for i in range(3):
                v = sp.vel[i] or 0.0
                if sp.pos[i] is not None:
                    v += g * (sp.pos[i] - p[i])
                out.append(v)
            return out
        if b is Behaviour.LAND:
            return [g * (self._hold[0] - p[0]), g * (self._hold[1] - p[1]),
                    self.flavour.land_speed]
        if b is Behaviour.RTL:
            dist = math.hypot(p[0], p[1])
            if self._rtl_landing or dist <= _RTL_LAND_RADIUS_M:
                if not self._rtl_landing:
                    self._rtl_landing = True
                    self._say(mav.MAV_SEVERITY_INFO, "RTL: landing at home")
                return [-g * p[0], -g * p[1], self.flavour.land_speed]
            speed = min(RTL_SPEED, g * dist)
            return [-p[0] / dist * speed, -p[1] / dist * speed, g * (self._hold[2] - p[2])]
        return [g * (self._hold[i] - p[i]) for i in range(3)]

    def _limit(self, v: list[float]) -> list[float]:
        c = self.config
        xy = math.hypot(v[0], v[1])
        scale = c.max_speed_xy / xy if xy > c.max_speed_xy else 1.0
        up = max(c.max_speed_up, c.takeoff_speed or 0.0)
        return [v[0] * scale, v[1] * scale, max(-up, min(c.max_speed_down, v[2]))]

    # --- helpers ------------------------------------------------------------------------------
    def _arming_refusal(self, t: float) -> str | None:
        mode = self._mode
        if not mode.can_arm:
            return f"not allowed in {mode.name}"
        if (mode.behaviour is Behaviour.EXTERNAL and self.flavour.stream_rule
                and not self.stream_present(t)):
            return f"{mode.name} without a setpoint stream"
        return None

    def _stopping_point(self) -> list[float]:
        if self._landed:
            return list(self._pos)
        tau = self.config.tau_s
        stop = [self._pos[i] + self._vel[i] * tau for i in range(3)]
        stop[2] = min(stop[2], 0.0)
        return stop

    def _enter(self, mode: Mode) -> None:
        self._mode = mode
        self._hold = self._stopping_point()
        self._takeoff_z = None
        self._touchdown_t = None
        self._rtl_landing = False
        if mode.behaviour is Behaviour.TAKEOFF:
            rel = max(self.flavour.default_takeoff_alt_m, -self._pos[2])
            self._takeoff_z = -rel
        if mode.behaviour is Behaviour.EXTERNAL and not self.flavour.count_setpoints_any_mode:
            self._setpoint = None  # ArduPilot: entering GUIDED holds until the first target
        self._say(mav.MAV_SEVERITY_INFO, f"Mode {mode.name}")

    def _disarm(self, text: str) -> None:
        self._armed = False
        self._pos[2] = 0.0
        self._vel = [0.0, 0.0, 0.0]
        self._landed = True
        self._touchdown_t = None
        self._hold = list(self._pos)
        if self._mode.behaviour is not Behaviour.TAKEOFF:
            self._takeoff_z = None
        self._say(mav.MAV_SEVERITY_INFO, text)

    def _say(self, severity: int, text: str) -> None:
        self._messages.append(StatusText(severity, text[:50]))
