"""A gamepad or joystick as the virtual master's input, and its force feedback (no I/O).

Linux evdev reports a stick as absolute axes (EV_ABS) with a range and a dead zone (the
device's absinfo: minimum, maximum, flat) and buttons as keys (EV_KEY); a synchronisation
event (EV_SYN) closes each report. A 3D mouse (3Dconnexion's SpaceMouse, through the kernel's
HID driver) reports its puck's displacement as relative axes (EV_REL) instead, each report
holding the current displacement; `RelativeAxis` scales it. `Gamepad` turns such events,
whatever reads them (python-evdev on a real device, a synthetic source in the tests), into the
deflection the `VirtualMaster` takes: east and north in the unit disc, zero unless the
dead-man button is held (when one is configured).

Force feedback: a device with FF_CONSTANT is sent F_m as a constant effect, its direction in
the kernel's encoding (0x0000 down, 0x4000 left, 0x8000 up, 0xC000 right: clockwise from
"down", the stick's south) and its level scaled so that the master's peak force is full scale;
a device with only FF_RUMBLE gets the force's size as rumble, a cue without a direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from activeteleop.services.operator.virtual_master import unit_disc

#: evdev event types and the codes used here (linux/input-event-codes.h)
EV_SYN, EV_KEY, EV_REL, EV_ABS = 0x00, 0x01, 0x02, 0x03
ABS_X, ABS_Y, ABS_RX, ABS_RY = 0x00, 0x01, 0x03, 0x04
REL_X, REL_Y = 0x00, 0x01
BTN_TRIGGER, BTN_SOUTH, BTN_TL, BTN_TR = 0x120, 0x130, 0x136, 0x137


@dataclass(frozen=True)
class AxisRange:
    """An axis's absinfo: raw values in [minimum, maximum], |offset from the centre| <= flat
    reads as zero (the dead zone)."""

    minimum: int = -32768
    maximum: int = 32767
    flat: int = 4000

    def __post_init__(self) -> None:
        if not self.maximum > self.minimum:
            raise ValueError(f"AxisRange: maximum {self.maximum} must exceed minimum "
                             f"{self.minimum}")
        if not 0 <= self.flat < (self.maximum - self.minimum) / 2:
            raise ValueError(f"AxisRange.flat must lie in [0, half the range), got {self.flat}")

    def normalise(self, raw: int) -> float:
        """raw -> [-1, 1], 0 inside the dead zone, rescaled so that its edge is 0."""
        centre = 0.5 * (self.maximum + self.minimum)
        half = 0.5 * (self.maximum - self.minimum)
        offset = min(max(raw - centre, -half), half)
        if abs(offset) <= self.flat:
            return 0.0
        return math.copysign((abs(offset) - self.flat) / (half - self.flat), offset)


@dataclass(frozen=True)
class RelativeAxis:
    """A relative axis reporting a displacement: |value| >= full_scale is full deflection,
    |value| <= flat reads as zero."""

    full_scale: int = 350
    flat: int = 20

    def __post_init__(self) -> None:
        if not 0 <= self.flat < self.full_scale:
            raise ValueError(f"RelativeAxis needs 0 <= flat < full_scale, got {self.flat}, "
                             f"{self.full_scale}")

    def normalise(self, raw: int) -> float:
        size = min(abs(raw), self.full_scale)
        if size <= self.flat:
            return 0.0
        return math.copysign((size - self.flat) / (self.full_scale - self.flat), raw)


@dataclass(frozen=True)
class StickMapping:
    """Which axes steer (x east, y north; evdev's y grows toward the user, hence invert_y),
    whether they are absolute (EV_ABS, with x_range and y_range) or relative (EV_REL, with
    relative), and which button is the dead-man (None: the stick alone, released when
    centred)."""

    x_code: int = ABS_X
    y_code: int = ABS_Y
    invert_y: bool = True
    deadman_code: int | None = BTN_TL
    x_range: AxisRange = AxisRange()
    y_range: AxisRange = AxisRange()
    axis_type: int = EV_ABS
    relative: RelativeAxis = RelativeAxis()

    def __post_init__(self) -> None:
        if self.axis_type not in (EV_ABS, EV_REL):
            raise ValueError(f"StickMapping.axis_type must be EV_ABS or EV_REL, got "
                             f"{self.axis_type}")

    def normalise(self, axis: AxisRange, raw: int) -> float:
        """One axis's raw value in [-1, 1] (axis: x_range or y_range, for EV_ABS)."""
        if self.axis_type == EV_REL:
            return self.relative.normalise(raw)
        return axis.normalise(raw)


#: Mappings of common devices: a gamepad's left stick with the left shoulder as dead-man, a
#: joystick with its trigger, a 3D mouse's puck (no dead-man: the puck springs back).
MAPPINGS = {
    "gamepad": StickMapping(),
    "joystick": StickMapping(deadman_code=BTN_TRIGGER),
    "spacemouse": StickMapping(x_code=REL_X, y_code=REL_Y, deadman_code=None,
                               axis_type=EV_REL),
}


class Gamepad:
    """Events in, the VirtualMaster's deflection out. A report takes effect at its EV_SYN."""

    def __init__(self, mapping: StickMapping | None = None) -> None:
        self.mapping = StickMapping() if mapping is None else mapping
        self._pending = {"x": 0.0, "y": 0.0}
        self._deadman_pending = False
        self._axes = np.zeros(2)
        self._deadman = False
        self.ignored = 0

    def on_event(self, ev_type: int, code: int, value: int) -> bool:
        """One evdev event; True at the EV_SYN that completes a report (the deflection may
        have changed). Events of other axes and buttons are counted in `ignored`."""
        m = self.mapping
        if ev_type == m.axis_type and code == m.x_code:
            self._pending["x"] = m.normalise(m.x_range, value)
        elif ev_type == m.axis_type and code == m.y_code:
            y = m.normalise(m.y_range, value)
            self._pending["y"] = -y if m.invert_y else y
        elif ev_type == EV_KEY and m.deadman_code is not None and code == m.deadman_code:
            self._deadman_pending = value != 0
        elif ev_type == EV_SYN:
            self._axes = np.array([self._pending["x"], self._pending["y"]])
            self._deadman = self._deadman_pending
            return True
        else:
            self.ignored += 1
        return False

    def held(self) -> bool:
        """The dead-man is held: its button, or (without one) the stick is off centre."""
        if self.mapping.deadman_code is not None:
            return self._deadman
        return bool(np.any(self._axes))

    def deflection(self) -> np.ndarray:
        """East, north in the unit disc; zero while a configured dead-man is not held."""
        if self.mapping.deadman_code is not None and not self._deadman:
            return np.zeros(2)
        return unit_disc(self._axes.copy())


def constant_effect(f_m: np.ndarray, max_force: float) -> tuple[int, int]:
    """(direction, level) of an FF_CONSTANT effect rendering the planar force F_m (east,
    north; N): direction in the kernel's encoding, clockwise from down, 0..0xFFFF; level
    0..0x7FFF, full scale at max_force (clamped)."""
    fx, fy = float(f_m[0]), float(f_m[1])
    size = math.hypot(fx, fy)
    if size == 0.0 or not math.isfinite(size):
        return 0, 0
    angle = math.atan2(-fx, -fy) % (2.0 * math.pi)          # 0 down, pi/2 left, pi up
    direction = round(angle / (2.0 * math.pi) * 0x10000) % 0x10000
    level = round(min(size / max_force, 1.0) * 0x7FFF)
    return direction, level


def rumble_magnitude(f_m: np.ndarray, max_force: float) -> int:
    """FF_RUMBLE strong magnitude 0..0xFFFF for the size of F_m (full scale at max_force): the
    fallback cue of a device without FF_CONSTANT."""
    size = math.hypot(float(f_m[0]), float(f_m[1]))
    if not math.isfinite(size):
        return 0
    return round(min(size / max_force, 1.0) * 0xFFFF)
