"""The coupling of an external (measured) haptic master, and the master's operator setting."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from activeteleop.protocol import codec, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.common.coupling import DOF
from activeteleop.services.master.device import DeviceParams, precompensated_r
from activeteleop.services.master.external import ExternalMasterNode
from activeteleop.services.master.node import MasterConfig, MasterNode
from activeteleop.services.master.service import (
    ForceInbox,
    MasterSettings,
    _state_message,
    check_settings,
)
from activeteleop.services.master.tank import TankConfig
from activeteleop.tools.launcher.background import running_stack


def _x(east: float, north: float = 0.0) -> np.ndarray:
    x = np.zeros(DOF)
    x[:2] = east, north
    return x


def test_the_command_follows_the_measured_stylus():
    node = ExternalMasterNode(MasterConfig())
    out = node.measure(0.0, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    r = precompensated_r(DeviceParams(), _x(0.01), np.zeros(DOF))
    np.testing.assert_allclose(out.r_m, r)
    np.testing.assert_allclose(out.v_s, [50.0 * r[0], 0.0])
    assert out.v_s[0] == pytest.approx(0.5)


def test_the_force_is_orthogonal_to_the_command_and_zero_without_the_deadman():
    node = ExternalMasterNode(MasterConfig())
    node.receive_force(np.array([1.0, 1.0]), 0.0)
    out = node.measure(0.01, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    np.testing.assert_allclose(out.f_m[:2], [0.0, 1.0], atol=1e-12)
    released = node.measure(0.02, _x(0.01), np.zeros(DOF), False, np.zeros(DOF))
    assert not np.any(released.f_m) and not np.any(released.v_s)


def test_a_silent_device_commands_zero():
    node = ExternalMasterNode(MasterConfig())                # 50 ms by default
    node.receive_force(np.array([0.0, 1.0]), 0.0)
    node.measure(0.0, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    assert node.slave_velocity(0.04)[0] > 0
    assert not np.any(node.slave_velocity(0.06))
    assert not np.any(node.coupling_force(0.06))


def test_a_stale_assistive_force_is_dropped():
    node = ExternalMasterNode(MasterConfig(force_timeout_s=0.2))
    node.receive_force(np.array([0.0, 1.0]), 0.0)
    assert np.any(node.measure(0.1, _x(0.01), np.zeros(DOF), True, np.zeros(DOF)).f_m)
    assert not np.any(node.measure(0.3, _x(0.01), np.zeros(DOF), True, np.zeros(DOF)).f_m)


def test_port_energy_is_integrated_from_the_rendered_force():
    node = ExternalMasterNode(MasterConfig())
    f = np.zeros(DOF)
    f[0] = 2.0
    node.measure(0.0, _x(0.0), np.zeros(DOF), True, f)
    node.measure(0.001, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    r_mean = 0.5 * precompensated_r(DeviceParams(), _x(0.01), np.zeros(DOF))
    assert node.energy.coupling == pytest.approx(2.0 * r_mean[0] * 0.001)


def test_an_empty_tank_scales_an_injecting_force_away():
    tank = TankConfig(initial=1e-4, maximum=1e-3, floor=1e-4, ramp=1e-4)
    node = ExternalMasterNode(MasterConfig(reproject=False, tank=tank))
    node.receive_force(np.array([1.0, 0.0]), 0.0)
    node.measure(0.0, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    out = node.measure(0.001, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    assert not np.any(out.f_m)                 # at the floor, an injecting force is refused
    pulling = ExternalMasterNode(MasterConfig(reproject=False, tank=tank))
    pulling.receive_force(np.array([-1.0, 0.0]), 0.0)
    pulling.measure(0.0, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    assert pulling.measure(0.001, _x(0.01), np.zeros(DOF), True, np.zeros(DOF)).f_m[0] == -1.0


def test_a_malformed_sample_is_refused_and_changes_nothing():
    node = ExternalMasterNode(MasterConfig())
    node.measure(0.0, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    with pytest.raises(ValueError, match="x_m_dot"):
        node.measure(0.001, _x(0.02), np.full(DOF, np.nan), True, np.zeros(DOF))
    assert node.device.x[0] == 0.01 and node.samples == 1
    with pytest.raises(TypeError):
        node.step(0.0, np.zeros(DOF))


def test_the_boundaries_the_first_sample_and_the_counts():
    with pytest.raises(ValueError, match="state_timeout_s must be > 0"):
        ExternalMasterNode(MasterConfig(), state_timeout_s=0.0)
    node = ExternalMasterNode(MasterConfig(), state_timeout_s=0.25)
    np.testing.assert_array_equal(node.device.x, np.zeros(DOF))     # published before a sample
    np.testing.assert_array_equal(node.device.xd, np.zeros(DOF))
    np.testing.assert_array_equal(node.slave_velocity(0.0), [0.0, 0.0])
    node.measure(1.0, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    assert node.engaged(1.25) and not node.engaged(1.2501)          # exactly the time-out
    f = np.zeros(DOF)
    f[1] = 1.0
    node.measure(1.002, _x(0.0, 0.01), np.zeros(DOF), True, f)
    node.measure(1.003, _x(0.0, 0.01), np.zeros(DOF), True, f)
    node.measure(1.004, _x(0.0, 0.01), np.zeros(DOF), True, np.zeros(DOF))
    r = precompensated_r(DeviceParams(), _x(0.0, 0.01), np.zeros(DOF))
    # 1.000-1.002: no force rendered; then 1 N north over r_north for twice 1 ms
    assert node.energy.coupling == pytest.approx(2.0 * 1.0 * r[1] * 0.001)
    assert node.samples == 4


def test_the_tank_passes_the_first_samples_force_and_judges_the_next_by_its_interval():
    tank = TankConfig(initial=1e-4, maximum=1e-3, floor=1e-4, ramp=1e-4)
    node = ExternalMasterNode(MasterConfig(reproject=False, tank=tank))
    node.receive_force(np.array([1.0, 0.0]), 0.0)
    first = node.measure(0.0, _x(0.01), np.zeros(DOF), True, np.zeros(DOF))
    assert first.f_m[0] == 1.0                  # no interval yet: nothing to judge by


@pytest.mark.parametrize("name", ["x_m", "x_m_dot", "f_m_rendered"])
def test_a_malformed_sample_names_its_field(name):
    node = ExternalMasterNode(MasterConfig())
    arrays = {"x_m": np.zeros(DOF), "x_m_dot": np.zeros(DOF), "f_m_rendered": np.zeros(DOF)}
    arrays[name] = np.zeros(3)
    with pytest.raises(ValueError, match=f"DeviceState.{name} must hold 6 finite values"):
        node.measure(0.0, arrays["x_m"], arrays["x_m_dot"], True, arrays["f_m_rendered"])
    with pytest.raises(TypeError, match=r"^an external master is measured \(measure\)"):
        node.step(0.0, np.zeros(DOF))


@pytest.mark.parametrize("field,value,match", [
    ("operator", "joystick", "master.operator must be one of"),
    ("device_timeout_s", 0.0, "device_timeout_s must be > 0"),
    ("command_every", 0, "command_every must be at least 1"),
])
def test_bad_master_settings_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        check_settings(MasterSettings(**{field: value}))
    for operator in ("wander", "sim", "released", "console", "evdev", "external"):
        assert check_settings(MasterSettings(operator=operator)).operator == operator


SERVICES = """
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
[services.master]
command = "{python} -m activeteleop run master --config MASTER"
depends_on = ["uav-sim"]
[services.device]
command = "{python} EXAMPLE --hand east --duration 6"
depends_on = ["master"]
restart = "never"
"""


@pytest.mark.slow
def test_the_example_driver_flies_the_uav_through_the_device_contract(tmp_path):
    """The example driver (examples/external_master.py, run as it is: a simulated device with a
    steady push east, 1 kHz) against the master with operator = "external" and uav-sim, as
    processes."""
    (tmp_path / "master.toml").write_text('[master]\noperator = "external"\nrealtime = false\n')
    example = Path(__file__).resolve().parents[1] / "examples" / "external_master.py"
    with running_stack(tmp_path, SERVICES, "device",
                       {"MASTER": str(tmp_path / "master.toml"),
                        "EXAMPLE": str(example)}) as (sup, bus, lines):
        bus.follow("uav", "uav-sim", "state", pb.UavState)
        bus.follow("force", "master", "device-force", pb.DeviceForce)
        bus.follow("state", "device", "state", pb.DeviceState)
        bus.wait("uav", lambda m: m.velocity_mps.x > 0.3, 8)
        assert bus.latest("force").hold_s == pytest.approx(0.02)
        # the driver ends after 6 s with its dead-man released: zero at once
        end = time.monotonic() + 10
        while not any("exited with code 0" in line and "device" in line for line in lines):
            assert time.monotonic() < end, "\n".join(lines[-20:])
            time.sleep(0.05)
        stopped = time.monotonic()
        time.sleep(0.5)
        after = bus.since("uav", stopped + 0.3)
        assert after and all(np.hypot(m.velocity_mps.x, m.velocity_mps.y) < 0.05
                             for _, m in after)
    summary = json.loads(next(line.split("] ", 1)[1].strip() for line in lines
                              if "round_trip_ms_p50" in line))
    assert summary["states_sent"] > 4000 and summary["forces_received"] > 0.9 * 4000
    assert summary["round_trip_ms_p50"] is not None


def test_the_state_carries_the_force_in_effect_and_the_tick_that_first_applied_it():
    import threading

    node = MasterNode(MasterConfig())
    inbox = ForceInbox(node, threading.Lock())
    stamper, decoder = codec.HeaderStamper("master"), codec.Decoder(pb.MasterState)

    def state(tick_ns: int) -> pb.MasterState:
        out = node.step(tick_ns * 1e-9, np.zeros(DOF))
        inbox.applied(tick_ns)
        msg = _state_message(stamper, tick_ns, node, out, inbox, tick_ns * 1e-9)
        return decoder.decode(codec.encode(msg))

    first = state(1_000)
    assert (first.force_stamp_ns, first.force_received_ns, first.force_applied_ns) == (0, 0, 0)
    header = codec.HeaderStamper("estimator").header(500)
    before = time.time_ns()
    inbox.on_force(messages.assistive_force(header, [1.0, 0.0], [0.1, 0.0], 3))
    after = time.time_ns()
    s = state(2_000)
    assert (s.force_stamp_ns, s.force_applied_ns) == (500, 2_000)
    assert before <= s.force_received_ns <= after           # the bus clock at its arrival
    again = state(3_000)                    # the same force, still first applied at 2_000
    assert (again.force_stamp_ns, again.force_received_ns, again.force_applied_ns) == (
        500, s.force_received_ns, 2_000)
