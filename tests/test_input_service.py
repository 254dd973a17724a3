"""The input service (`activeteleop run input`) with a synthetic evdev device behind the
interface python-evdev fills on a real one: this machine has no /dev/uinput and no input
device, so no kernel device can be made. The service runs in the test's process against
uav-sim and the master (operator = "evdev") as real processes over Zenoh on loopback."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.input.device import SyntheticDevice
from activeteleop.services.input.service import (
    Feedback,
    InputService,
    InputSettings,
    check_settings,
    device_mapping,
    feedback_kind,
    open_device,
)
from activeteleop.services.operator.gamepad import (
    ABS_X,
    BTN_TL,
    EV_ABS,
    EV_KEY,
    EV_SYN,
    MAPPINGS,
    AxisRange,
)
from activeteleop.services.runtime.zenoh_node import ZenohNode, now_ns
from activeteleop.tools.launcher.background import running_stack

SERVICES = """
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
[services.master]
command = "{python} -m activeteleop run master --config MASTER"
depends_on = ["uav-sim"]
"""


def test_the_feedback_follows_the_force_and_is_refreshed_but_not_repeated():
    fb = Feedback("constant", 3.3)
    north = np.array([0.0, 1.65, 0, 0, 0, 0])
    assert fb.effect(north, 0.0) == ("constant", 0x8000, round(0.5 * 0x7FFF))
    assert fb.effect(north, 0.1) is None                      # unchanged, not yet stale
    assert fb.effect(north, 0.25) is not None                 # refreshed every 200 ms
    assert fb.effect(np.zeros(6), 0.3) == ("constant", 0, 0)  # stopped at once
    assert fb.effect(np.zeros(6), 1.0) is None                # silence is not refreshed
    assert fb.effect(np.array([0.01, 0, 0, 0, 0, 0]), 1.1) is None   # under 1/64: silent


def test_rumble_is_the_fallback_and_off_means_off():
    rumble_only = SyntheticDevice(constant=False, rumble=True)
    assert feedback_kind("auto", rumble_only) == "rumble"
    assert feedback_kind("constant", rumble_only) == "off"
    assert feedback_kind("auto", SyntheticDevice(constant=False, rumble=False)) == "off"
    assert feedback_kind("off", SyntheticDevice()) == "off"
    assert feedback_kind("auto", SyntheticDevice()) == "constant"
    fb = Feedback("rumble", 3.3)
    assert fb.effect(np.array([3.3, 0, 0, 0, 0, 0]), 0.0) == ("rumble", 0xFFFF)


def test_the_device_axis_ranges_replace_the_mappings_defaults():
    device = SyntheticDevice(axes=AxisRange(0, 255, 10))
    mapping = device_mapping(MAPPINGS["gamepad"], device)
    assert mapping.x_range == AxisRange(0, 255, 10) and mapping.deadman_code == BTN_TL
    assert device_mapping(MAPPINGS["spacemouse"], device) == MAPPINGS["spacemouse"]


@pytest.mark.parametrize("field,value,match", [("mapping", "wheel", "input.mapping"),
                                               ("feedback", "loud", "input.feedback"),
                                               ("input_hz", 0.0, "input.input_hz")])
def test_bad_settings_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        check_settings(InputSettings(**{field: value}))


def test_no_device_is_a_clear_error(monkeypatch):
    monkeypatch.setattr("activeteleop.services.input.service.find_device", lambda *a: None)
    with pytest.raises(OSError, match="no input device with the gamepad mapping's axes"):
        open_device(InputSettings())


@pytest.mark.slow
def test_a_synthetic_gamepad_flies_the_uav_and_feels_the_cue(tmp_path, monkeypatch):
    (tmp_path / "master.toml").write_text('[master]\noperator = "evdev"\nrealtime = false\n')
    with running_stack(tmp_path, SERVICES, "master",
                       {"MASTER": str(tmp_path / "master.toml")}) as (sup, bus, _):
        bus.follow("uav", "uav-sim", "state", pb.UavState)
        bus.follow("input", "operator", "input", pb.OperatorInput)
        for name, value in sup.join_env().items():
            monkeypatch.setenv(name, value)
        zn = ZenohNode("input", install_signals=False)
        device = SyntheticDevice()
        service = InputService(InputSettings(), device, zn)
        runner = threading.Thread(target=service.run, args=(zn.stop,), daemon=True)
        runner.start()
        stop_forces = threading.Event()

        def assistive_forces() -> None:                  # a cue toward the north, fresh
            key = keys.key("uav1", "estimator", "force")
            stamper = codec.HeaderStamper("estimator")
            while not stop_forces.is_set():
                msg = messages.assistive_force(stamper.header(now_ns()), [0.0, 2.0], [0, 0], 1)
                bus.session.put(key, codec.encode(msg),
                                encoding=codec.encoding(pb.AssistiveForce))
                time.sleep(0.05)

        forces = threading.Thread(target=assistive_forces, daemon=True)
        try:
            device.push((EV_KEY, BTN_TL, 1), (EV_ABS, ABS_X, 32767), (EV_SYN, 0, 0))
            bus.wait("uav", lambda m: m.velocity_mps.x > 1.0, 5)
            sent = bus.latest("input")
            assert sent.deadman and sent.header.source == "input" and sent.device == "evdev"
            forces.start()
            # the master's F_m (north, orthogonal to the eastward command) reaches the hand
            deadline = time.monotonic() + 5
            while not any(level > 0 for _, level in device.constant):
                assert time.monotonic() < deadline, device.constant
                time.sleep(0.02)
            direction, level = next((d, lv) for d, lv in device.constant if lv > 0)
            assert abs(direction - 0x8000) < 0x0400 and level > 0.3 * 0x7FFF
            # the cue bends the command north, the pilot still holding east
            bus.wait("uav", lambda m: m.velocity_mps.y > 0.1 and m.velocity_mps.x > 1.0, 3)
            # the dead-man let go: hover within 0.5 s
            device.push((EV_KEY, BTN_TL, 0), (EV_SYN, 0, 0))
            released = time.monotonic()
            time.sleep(0.7)
            after = bus.since("uav", released + 0.5)
            assert after and all(np.hypot(m.velocity_mps.x, m.velocity_mps.y) < 0.05
                                 for _, m in after)
            assert not bus.latest("input").deadman
        finally:
            stop_forces.set()
            zn.stop.set()
            runner.join(timeout=5)
            zn.close()
        assert not runner.is_alive()
        assert device.constant[-1] == (0, 0)               # the effect stopped on exit
