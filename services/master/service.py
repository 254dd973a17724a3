"""`activeteleop run master`: the master station over Zenoh (a thin shell around MasterNode).

The 1 kHz device loop (sleep until each deadline). ``operator`` says who holds the stylus:

- ``"wander"`` (or ``"sim"``): the simulated person, HumanArm with a seeded WanderIntention;
  ``"released"``: nobody (the stylus let go);
- ``"console"`` / ``"evdev"`` / ``"foxglove"``: a pilot through a virtual master
  (services/operator/virtual_master.py), from the OperatorInput on ``operator/input`` whose
  header.source is ``operator-console``, ``input`` or ``viz`` (Foxglove's Teleop panel,
  services/viz/operator_station.py; the other sources are ignored, so two inputs never fight);
  an input older than 200 ms or a released dead-man is zero;
- ``"external"``: a haptic master with its own driver (docs/operator.md, external.py): each
  DeviceState on ``device/state`` is answered at once with its DeviceForce on
  ``master/device-force``; the loop then only publishes. ``device_timeout_s``: a device
  silent for longer commands zero; ``device_hold_s``: how long the driver may render a force.

Publishes the VelocityCommand every `command_every` ticks (200 Hz by
default) and MasterState every `state_every` ticks (50 Hz); applies the received AssistiveForce
(MasterNode drops a force whose stamp is older than 200 ms to zero). Settings for delayed links:
``force_timeout_s``, ``reproject`` (false: F_a applied as received) and ``tank`` with
``tank_initial``, ``tank_maximum``, ``tank_floor``, ``tank_ramp``, ``tank_harvest`` (the
energy tank of tank.py; its level is in MasterState). ``realtime`` (true): the loop's thread
in SCHED_FIFO at ``realtime_priority`` and the collector quieted (services/runtime/realtime.py),
and the session's threads (Zenoh's, the callbacks) at ``session_priority`` (47), where the
system allows it; the log says which.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.master.external import ExternalMasterNode
from activeteleop.services.master.node import MasterConfig, MasterNode, MasterOutput
from activeteleop.services.master.tank import TankConfig
from activeteleop.services.operator.arm import (
    ArmParams,
    HumanArm,
    Operator,
    ReleasedMaster,
    WanderIntention,
)
from activeteleop.services.operator.virtual_master import VirtualMaster
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.realtime import (
    MASTER_LOOP,
    MASTER_SESSION,
    realtime_loop,
    realtime_thread,
)
from activeteleop.services.runtime.settings import SettingsError, load_checked
from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode, now_ns

SERVICE = "master"
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MasterSettings:
    seed: int = 1
    rate_hz: float = 1000.0
    command_every: int = 5
    state_every: int = 20
    operator: str = "wander"  # OPERATORS
    operator_speed: float = 1.0
    acceptance: float = 0.5
    feedback: bool = True
    force_timeout_s: float = 0.2
    reproject: bool = True
    tank: bool = False
    tank_initial: float = TankConfig.initial
    tank_maximum: float = TankConfig.maximum
    tank_floor: float = TankConfig.floor
    tank_ramp: float = TankConfig.ramp
    tank_harvest: float = TankConfig.harvest
    realtime: bool = True
    realtime_priority: int = MASTER_LOOP
    session_priority: int = MASTER_SESSION
    device_timeout_s: float = 0.05
    device_hold_s: float = 0.02
    force_from: str = "estimator"   # FORCE_SOURCES: "group" for a fleet (services/fleet)
    state_from: str = "uav-sim"     # STATE_SOURCES


#: The operator settings, and the header.source of the OperatorInput each takes.
SIMULATED_OPERATORS = ("wander", "sim", "released")
INPUT_SOURCES = {"console": "operator-console", "evdev": "input", "foxglove": "viz"}
OPERATORS = (*SIMULATED_OPERATORS, *INPUT_SOURCES, "external")
#: Who sends the master its force F_a and the vehicle's state: the vehicle's estimator and
#: simulator, or for a fleet the group service (the master then runs under keys.FLEET).
FORCE_SOURCES = ("estimator", "group")
STATE_SOURCES = ("uav-sim", "group")


def check_settings(s: MasterSettings) -> MasterSettings:
    """s, or ValueError naming the first bad field (the types were checked on loading)."""
    if s.operator not in OPERATORS:
        raise ValueError(f"{SERVICE}.operator must be one of {', '.join(OPERATORS)}, got "
                         f"{s.operator!r}")
    for name, choices in (("force_from", FORCE_SOURCES), ("state_from", STATE_SOURCES)):
        if getattr(s, name) not in choices:
            raise ValueError(f"{SERVICE}.{name} must be one of {', '.join(choices)}, got "
                             f"{getattr(s, name)!r}")
    for name in ("rate_hz", "force_timeout_s", "device_timeout_s", "device_hold_s"):
        if not getattr(s, name) > 0:
            raise ValueError(f"{SERVICE}.{name} must be > 0, got {getattr(s, name)!r}")
    for name in ("command_every", "state_every"):
        if getattr(s, name) < 1:
            raise ValueError(f"{SERVICE}.{name} must be at least 1, got {getattr(s, name)!r}")
    return s


def master_config(s: MasterSettings) -> MasterConfig:
    """The node's configuration of the settings (ValueError for bad tank figures)."""
    tank = None
    if s.tank:
        tank = TankConfig(initial=s.tank_initial, maximum=s.tank_maximum, floor=s.tank_floor,
                          ramp=s.tank_ramp, harvest=s.tank_harvest)
    return MasterConfig(rate_hz=s.rate_hz, force_timeout_s=s.force_timeout_s,
                        reproject=s.reproject, tank=tank)


def simulated_operator(s: MasterSettings, node: MasterNode) -> Operator:
    """The simulated person of the settings (SIMULATED_OPERATORS)."""
    if s.operator == "released":
        return ReleasedMaster()
    intention = WanderIntention(np.random.default_rng(s.seed), speed=s.operator_speed)
    return HumanArm(ArmParams(acceptance=s.acceptance), intention, node.config.velocity_scale)


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_checked(config, SERVICE, MasterSettings(), check_settings)
    try:
        node_config = master_config(s)
    except ValueError as exc:
        raise SettingsError(f"{config}: {exc}") from None
    if s.operator == "external":
        return run_external(s, ExternalMasterNode(node_config, s.device_timeout_s))
    return run_device_loop(s, MasterNode(node_config))


def _realtime_session(s: MasterSettings) -> None:
    """Before the session opens: the threads it starts inherit the session priority."""
    if s.realtime:
        refused = realtime_thread(s.session_priority)
        _log.info("session threads: %s", refused or f"SCHED_FIFO priority {s.session_priority}")


def _start_realtime(s: MasterSettings) -> None:
    if s.realtime:
        _log.info("device loop: %s", realtime_loop(s.realtime_priority))


def _state_message(pub, stamp: int, node: MasterNode, out: MasterOutput,
                   forces: ForceInbox, t: float) -> pb.MasterState:
    dev, tank = node.device, node.tank
    return messages.master_state(
        pub.header(stamp), dev.x, dev.xd, out.r_m, out.f_m,
        feedback_enabled=node.feedback_enabled, force_fresh=forces.fresh(t),
        tank_level=None if tank is None else tank.level,
        coupling_energy=node.energy.coupling,
        tank_available=0.0 if tank is None else tank.available,
        force_stamp_ns=forces.stamp_ns, force_received_ns=forces.received_ns,
        force_applied_ns=forces.applied_ns)


class ForceInbox:
    """Hands each AssistiveForce to the node, stamped with its local time of receipt (see
    zenoh_node: clocks), says whether one is fresh, and keeps the stamp of the force in effect,
    its arrival (bus clock) and the tick that first applied it (`applied`, called by the loop
    after each step)."""

    def __init__(self, node: MasterNode, lock: threading.Lock) -> None:
        self.node = node
        self.lock = lock
        self.received_s = -np.inf
        self.stamp_ns = self.received_ns = self.applied_ns = 0
        self._arrived: tuple[int, int] | None = None

    def on_force(self, msg: pb.AssistiveForce) -> None:
        received_s, received_ns = zenoh_node.local_time_s(), now_ns()
        with self.lock:
            self.node.receive_force(messages.vector(msg.f_a_n), received_s)
            self.received_s = received_s
            self._arrived = (msg.header.stamp_ns, received_ns)

    def applied(self, tick_stamp_ns: int) -> None:
        """The step just taken (at tick_stamp_ns) used the newest force: call under the lock."""
        if self._arrived is not None:
            (self.stamp_ns, self.received_ns), self.applied_ns = self._arrived, tick_stamp_ns
            self._arrived = None

    def fresh(self, t: float) -> bool:
        return t - self.received_s <= self.node.config.force_timeout_s


def run_device_loop(s: MasterSettings, node: MasterNode) -> int:
    """The simulated device at s.rate_hz, held by a simulated person or a virtual master."""
    node.feedback_enabled = s.feedback
    lock = threading.Lock()
    uav_xy = np.zeros(2)
    forces = ForceInbox(node, lock)
    t0 = time.time_ns()
    if s.operator in INPUT_SOURCES:
        operator: Operator = VirtualMaster()
    else:
        operator = simulated_operator(s, node)
    input_source = INPUT_SOURCES.get(s.operator)
    pilot = [""]

    def on_uav(msg: pb.UavState) -> None:
        xy = messages.vector(msg.position_m)[:2]
        with lock:
            uav_xy[:] = xy

    def on_input(msg: pb.OperatorInput) -> None:
        if msg.header.source != input_source:
            return
        with lock:
            if msg.deadman:
                operator.set_input(messages.seconds(now_ns() - t0), messages.vector(msg.deflection))
            else:
                operator.release()
        who = f"{msg.pilot or '?'} ({msg.device or '?'})"
        if who != pilot[0]:
            pilot[0] = who
            _log.info("input from %s: %s", input_source, who)

    _realtime_session(s)
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    try:
        cmd_pub = zn.publisher("command")
        state_pub = zn.publisher("state")
        zn.subscribe(s.force_from, "force", forces.on_force,
                     max_age_s=node.config.force_timeout_s)
        zn.subscribe(s.state_from, "state", on_uav)
        if input_source is not None:
            zn.subscribe("operator", "input", on_input,
                         max_age_s=operator.params.input_timeout_s)
            _log.info("operator: a virtual master on the input of %s", input_source)
        zn.ready()
        _start_realtime(s)
        loop = Periodic(s.rate_hz, zn.stop)
        tick = 0
        stamp = now_ns()
        while not zn.stop.is_set():
            t = zenoh_node.local_time_s()
            dev = node.device
            with lock:
                xy = uav_xy.copy()
                f_h = operator.force(messages.seconds(stamp - t0), dev.x, dev.xd, xy)
                # the device model advances by a fixed tick: replay the ticks a late wake-up
                # skipped so that the simulated device stays on real time
                for _ in range(loop.skipped):
                    node.step(t, f_h)
                out = node.step(t, f_h)
                forces.applied(stamp)
            if tick % s.command_every == 0:
                cmd_pub.put(messages.velocity_command(cmd_pub.header(stamp), out.v_s))
            if tick % s.state_every == 0:
                with lock:
                    msg = _state_message(state_pub, stamp, node, out, forces, t)
                state_pub.put(msg)
            tick += 1
            stamp = loop.wait()
        _log.info("stopping after %d ticks (%d overruns); coupling energy into the master %.3e"
                  "%s", loop.ticks, loop.overruns, node.energy.coupling,
                  "" if node.tank is None else
                  f", tank {node.tank.level:.3e} of {node.tank.available:.3e} available")
    finally:
        zn.close()
    return 0


def run_external(s: MasterSettings, node: ExternalMasterNode) -> int:
    """An external master (external.py): every DeviceState answered with its DeviceForce; the
    loop at s.rate_hz publishes the command and the state."""
    node.feedback_enabled = s.feedback
    lock = threading.Lock()
    forces = ForceInbox(node, lock)
    last_out = [MasterOutput(v_s=np.zeros(2), r_m=np.zeros(6), f_m=np.zeros(6))]

    _realtime_session(s)
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    force_pub = zn.publisher("device-force")

    def on_device(msg: pb.DeviceState) -> None:
        with lock:
            out = node.measure(zenoh_node.local_time_s(), np.asarray(msg.x_m),
                               np.asarray(msg.x_m_dot), msg.deadman,
                               np.asarray(msg.f_m_rendered))
            last_out[0] = out
            forces.applied(now_ns())
        force_pub.put(messages.device_force(force_pub.header(msg.header.stamp_ns), out.f_m,
                                            s.device_hold_s))

    try:
        cmd_pub = zn.publisher("command")
        state_pub = zn.publisher("state")
        zn.subscribe(s.force_from, "force", forces.on_force,
                     max_age_s=node.config.force_timeout_s)
        zn.subscribe("device", "state", on_device, max_age_s=s.device_timeout_s)
        zn.ready()
        _log.info("operator: an external master on device/state (silent for %.0f ms: zero)",
                  1e3 * s.device_timeout_s)
        _start_realtime(s)
        loop = Periodic(s.rate_hz, zn.stop)
        tick = 0
        stamp = now_ns()
        while not zn.stop.is_set():
            t = zenoh_node.local_time_s()
            with lock:
                v_s = node.slave_velocity(t)
                out = last_out[0]
            if tick % s.command_every == 0:
                cmd_pub.put(messages.velocity_command(cmd_pub.header(stamp), v_s))
            if tick % s.state_every == 0:
                with lock:
                    msg = _state_message(state_pub, stamp, node, out, forces, t)
                state_pub.put(msg)
            tick += 1
            stamp = loop.wait()
        _log.info("stopping after %d ticks; %d device samples; coupling energy into the master "
                  "%.3e", loop.ticks, node.samples, node.energy.coupling)
    finally:
        zn.close()
    return 0
