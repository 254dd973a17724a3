"""The input service's device: a Linux evdev device through python-evdev, or a synthetic one
behind the same interface (the tests, and machines without an input device or /dev/uinput).

`InputDevice` is what the service needs: the events that arrived (type, code, value), the
absinfo of an axis, whether the device has FF_CONSTANT or FF_RUMBLE, and a way to play a
constant force or a rumble (each replaces the one before; zero stops it).
"""

from __future__ import annotations

import contextlib
import select
from collections import deque
from typing import Protocol

from activeteleop.services.operator.gamepad import EV_ABS, AxisRange

Event = tuple[int, int, int]
#: evdev's force-feedback codes (linux/input-event-codes.h)
EV_FF, FF_RUMBLE, FF_CONSTANT = 0x15, 0x50, 0x52
#: How long one uploaded effect plays, ms; it is re-sent well before it ends.
EFFECT_LENGTH_MS = 500


class InputDevice(Protocol):
    name: str
    has_constant: bool
    has_rumble: bool

    def read(self, timeout_s: float) -> list[Event]:
        """The events that arrived, waiting up to timeout_s for the first."""

    def absinfo(self, code: int) -> AxisRange | None:
        """The range of an absolute axis (None: the device has no such axis)."""

    def has_axes(self, axis_type: int, codes: tuple[int, ...]) -> bool:
        """The device reports these axes of this type (EV_ABS or EV_REL)."""

    def play_constant(self, direction: int, level: int) -> None:
        """Play FF_CONSTANT with this direction and level (level 0: stop)."""

    def play_rumble(self, magnitude: int) -> None:
        """Play FF_RUMBLE with this strong magnitude (0: stop)."""

    def close(self) -> None: ...


class EvdevDevice:
    """A device node (/dev/input/eventN) through python-evdev."""

    def __init__(self, path: str) -> None:
        import evdev  # Linux only
        from evdev import ff

        self._evdev, self._ff = evdev, ff
        self.dev = evdev.InputDevice(path)
        self.name = f"{self.dev.name} ({path})"
        caps = self.dev.capabilities(absinfo=False)
        self._caps = caps
        ff_codes = set(caps.get(EV_FF, []))
        self.has_constant = FF_CONSTANT in ff_codes
        self.has_rumble = FF_RUMBLE in ff_codes
        self._effects: dict[int, int] = {}

    def read(self, timeout_s: float) -> list[Event]:
        ready, _, _ = select.select([self.dev.fd], [], [], timeout_s)
        if not ready:
            return []
        try:
            return [(e.type, e.code, e.value) for e in self.dev.read()]
        except BlockingIOError:
            return []

    def absinfo(self, code: int) -> AxisRange | None:
        if code not in self._caps.get(EV_ABS, []):
            return None
        info = self.dev.absinfo(code)
        return AxisRange(minimum=info.min, maximum=info.max, flat=info.flat)

    def has_axes(self, axis_type: int, codes: tuple[int, ...]) -> bool:
        return set(codes) <= set(self._caps.get(axis_type, []))

    def _play(self, kind: int, payload, direction: int) -> None:
        ff = self._ff
        effect = ff.Effect(kind, self._effects.get(kind, -1), direction, ff.Trigger(0, 0),
                           ff.Replay(EFFECT_LENGTH_MS, 0), payload)
        self._effects[kind] = self.dev.upload_effect(effect)
        self.dev.write(EV_FF, self._effects[kind], 1)

    def play_constant(self, direction: int, level: int) -> None:
        ff = self._ff
        self._play(FF_CONSTANT, ff.EffectType(
            ff_constant_effect=ff.Constant(level, ff.Envelope(0, 0, 0, 0))), direction)

    def play_rumble(self, magnitude: int) -> None:
        ff = self._ff
        self._play(FF_RUMBLE, ff.EffectType(ff_rumble_effect=ff.Rumble(magnitude, 0)), 0)

    def close(self) -> None:
        for effect_id in self._effects.values():
            with contextlib.suppress(OSError):
                self.dev.erase_effect(effect_id)
        self.dev.close()


def find_device(axis_type: int, codes: tuple[int, ...]) -> str | None:
    """The path of the first evdev device reporting these axes (None: none, or no access)."""
    try:
        import evdev
    except ImportError:
        return None
    for path in evdev.list_devices():
        try:
            dev = evdev.InputDevice(path)
        except OSError:
            continue
        try:
            if set(codes) <= set(dev.capabilities(absinfo=False).get(axis_type, [])):
                return path
        finally:
            dev.close()
    return None


class SyntheticDevice:
    """A scripted device: `push` queues events, the played effects are recorded."""

    def __init__(self, name: str = "synthetic gamepad", *, constant: bool = True,
                 rumble: bool = True, axes: AxisRange | None = None,
                 axis_type: int = EV_ABS) -> None:
        self.name = name
        self.has_constant = constant
        self.has_rumble = rumble
        self.axis_type = axis_type
        self._range = axes or AxisRange()
        self._queue: deque[Event] = deque()
        self.constant: list[tuple[int, int]] = []
        self.rumble: list[int] = []
        self.closed = False

    def push(self, *events: Event) -> None:
        self._queue.extend(events)

    def read(self, timeout_s: float) -> list[Event]:
        if not self._queue:
            select.select([], [], [], timeout_s)       # a sleep the way a device would wait
            return []
        out = list(self._queue)
        self._queue.clear()
        return out

    def absinfo(self, code: int) -> AxisRange | None:
        return self._range if self.axis_type == EV_ABS else None

    def has_axes(self, axis_type: int, codes: tuple[int, ...]) -> bool:
        return axis_type == self.axis_type

    def play_constant(self, direction: int, level: int) -> None:
        self.constant.append((direction, level))

    def play_rumble(self, magnitude: int) -> None:
        self.rumble.append(magnitude)

    def close(self) -> None:
        self.closed = True

