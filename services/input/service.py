"""`activeteleop run input`: a gamepad, joystick or 3D mouse on this host as the pilot's input.

Reads a Linux evdev device (``device``: its /dev/input/eventN path, or empty for the first
device with the mapping's axes) through python-evdev, maps it with ``mapping`` (gamepad.py's
MAPPINGS: ``gamepad``, ``joystick``, ``spacemouse``) and publishes the deflection as
OperatorInput on ``operator/input`` at ``input_hz`` (header.source ``input``: the master takes
it with ``operator = "evdev"``). The dead-man is the mapping's button (a gamepad's left
shoulder, a joystick's trigger) or, for a 3D mouse, the puck being off centre.

Force feedback renders the master's F_m (MasterState.f_m, the coupling (13)): an FF_CONSTANT
effect pointing along the planar force, full scale at ``max_force``; a device with only
FF_RUMBLE rumbles with the force's size; ``feedback = "auto" | "constant" | "rumble" |
"off"``. An effect is re-sent when it changes (quantised to 1/64 of full scale) and every
200 ms; F_m is zero when MasterState stops (older than 200 ms).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.input.device import EvdevDevice, InputDevice, find_device
from activeteleop.services.operator.gamepad import (
    EV_ABS,
    MAPPINGS,
    Gamepad,
    StickMapping,
    constant_effect,
    rumble_magnitude,
)
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.settings import load_checked
from activeteleop.services.runtime.zenoh_node import ZenohNode, now_ns

SERVICE = "input"
FEEDBACK = ("auto", "constant", "rumble", "off")
#: How often a held effect is sent again (it plays for device.EFFECT_LENGTH_MS).
REFRESH_S = 0.2
#: MasterState older than this: F_m counts as zero.
STATE_TIMEOUT_S = 0.2
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InputSettings:
    device: str = ""
    mapping: str = "gamepad"
    input_hz: float = 50.0
    feedback: str = "auto"
    max_force: float = 3.3


def check_settings(s: InputSettings) -> InputSettings:
    """s, or ValueError naming the first bad field."""
    if s.mapping not in MAPPINGS:
        raise ValueError(f"{SERVICE}.mapping must be one of {', '.join(MAPPINGS)}, got "
                         f"{s.mapping!r}")
    if s.feedback not in FEEDBACK:
        raise ValueError(f"{SERVICE}.feedback must be one of {', '.join(FEEDBACK)}, got "
                         f"{s.feedback!r}")
    for name in ("input_hz", "max_force"):
        if not getattr(s, name) > 0:
            raise ValueError(f"{SERVICE}.{name} must be > 0, got {getattr(s, name)!r}")
    return s


def feedback_kind(setting: str, device: InputDevice) -> str:
    """"constant", "rumble" or "off": what the setting asks and the device can do."""
    if setting == "off":
        return "off"
    if setting in ("auto", "constant") and device.has_constant:
        return "constant"
    if setting in ("auto", "rumble") and device.has_rumble:
        return "rumble"
    return "off"


def device_mapping(mapping: StickMapping, device: InputDevice) -> StickMapping:
    """The mapping with the device's own axis ranges (absinfo) where it reports them."""
    if mapping.axis_type != EV_ABS:
        return mapping
    x = device.absinfo(mapping.x_code) or mapping.x_range
    y = device.absinfo(mapping.y_code) or mapping.y_range
    return StickMapping(mapping.x_code, mapping.y_code, mapping.invert_y, mapping.deadman_code,
                        x, y, mapping.axis_type, mapping.relative)


class Feedback:
    """Which effect to play for F_m, and when (module docstring); no I/O."""

    QUANTUM = 1.0 / 64.0

    def __init__(self, kind: str, max_force: float) -> None:
        self.kind = kind
        self.max_force = max_force
        self._last: tuple | None = None
        self._sent_at = -np.inf

    def effect(self, f_m: np.ndarray, t: float) -> tuple | None:
        """("constant", direction, level) or ("rumble", magnitude) to send at t, or None."""
        if self.kind == "off":
            return None
        planar = np.asarray(f_m, dtype=float)[:2]
        size = float(np.hypot(*planar))
        if round(size / self.max_force / self.QUANTUM) == 0:
            planar = np.zeros(2)
        if self.kind == "constant":
            direction, level = constant_effect(planar, self.max_force)
            key = ("constant", direction >> 10, level >> 9)
            out = ("constant", direction, level)
        else:
            magnitude = rumble_magnitude(planar, self.max_force)
            key = ("rumble", magnitude >> 10)
            out = ("rumble", magnitude)
        if key == self._last and t - self._sent_at < REFRESH_S:
            return None
        if key == self._last and not any(out[1:]):
            return None                                 # silence needs no refresh
        self._last, self._sent_at = key, t
        return out


def play(device: InputDevice, effect: tuple) -> None:
    if effect[0] == "constant":
        device.play_constant(effect[1], effect[2])
    else:
        device.play_rumble(effect[1])


class InputService:
    """The loop of the service around one device (run until stop is set)."""

    def __init__(self, s: InputSettings, device: InputDevice, zn: ZenohNode) -> None:
        self.s = s
        self.device = device
        self.zn = zn
        self.pad = Gamepad(device_mapping(MAPPINGS[s.mapping], device))
        self.feedback = Feedback(feedback_kind(s.feedback, device), s.max_force)
        self.lock = threading.Lock()
        self._f_m = np.zeros(6)
        self._f_m_time = -np.inf
        self.pub = zn.publisher("input", service="operator")
        zn.subscribe("master", "state", self._on_state)

    def _on_state(self, msg: pb.MasterState) -> None:
        with self.lock:
            self._f_m = np.asarray(msg.f_m, dtype=float)
            self._f_m_time = time.monotonic()

    def publish(self, released: bool = False) -> None:
        held = self.pad.held() and not released
        deflection = self.pad.deflection() if held else np.zeros(2)
        self.pub.put(messages.operator_input(self.pub.header(now_ns()), deflection, held,
                                             self.device.name[:64], "evdev"))

    def run(self, stop: threading.Event) -> None:
        period = 1.0 / self.s.input_hz
        next_publish = time.monotonic()
        _log.info("input from %s, mapping %s, force feedback %s", self.device.name,
                  self.s.mapping, self.feedback.kind)
        try:
            while not stop.is_set():
                for event in self.device.read(max(0.0, next_publish - time.monotonic())):
                    self.pad.on_event(*event)
                now = time.monotonic()
                if now < next_publish:
                    continue
                next_publish = max(next_publish + period, now)
                self.publish()
                with self.lock:
                    fresh = now - self._f_m_time <= STATE_TIMEOUT_S
                    f_m = self._f_m if fresh else np.zeros(6)
                effect = self.feedback.effect(f_m, now)
                if effect is not None:
                    play(self.device, effect)
        finally:
            self.publish(released=True)
            if self.feedback.kind != "off":
                play(self.device, ("constant", 0, 0) if self.feedback.kind == "constant"
                     else ("rumble", 0))


def open_device(s: InputSettings) -> InputDevice:
    """The configured device, or the first one with the mapping's axes (OSError if none)."""
    mapping = MAPPINGS[s.mapping]
    path = s.device or find_device(mapping.axis_type, (mapping.x_code, mapping.y_code))
    if not path:
        raise OSError(f"no input device with the {s.mapping} mapping's axes found (set "
                      f"{SERVICE}.device to its /dev/input/eventN path; the user needs read "
                      "access, e.g. the input group)")
    return EvdevDevice(path)


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_checked(config, SERVICE, InputSettings(), check_settings)
    try:
        device = open_device(s)
    except OSError as exc:
        print(f"activeteleop run {SERVICE}: {exc}", file=sys.stderr)
        return 2
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    try:
        service = InputService(s, device, zn)
        zn.ready()
        service.run(zn.stop)
    finally:
        device.close()
        zn.close()
    return 0
