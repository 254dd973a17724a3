"""`activeteleop run master`: the master station over Zenoh (a thin shell around MasterNode).

The 1 kHz device loop (sleep until each deadline) with the simulated operator (HumanArm with a
seeded WanderIntention). Publishes the VelocityCommand every `command_every` ticks (200 Hz by
default) and MasterState every `state_every` ticks (50 Hz); applies the received AssistiveForce
(MasterNode drops a force whose stamp is older than 200 ms to zero). Settings for delayed links:
``force_timeout_s``, ``reproject`` (false: F_a applied as received) and ``tank`` with
``tank_initial``, ``tank_maximum``, ``tank_floor``, ``tank_ramp``, ``tank_harvest`` (the
energy tank of tank.py; its level is in MasterState). ``realtime`` (true): the loop's thread
in SCHED_FIFO at ``realtime_priority`` and the collector quieted (services/runtime/realtime.py),
where the system allows it; the log says which.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.master.node import MasterConfig, MasterNode
from activeteleop.services.master.tank import TankConfig
from activeteleop.services.operator.arm import ArmParams, HumanArm, ReleasedMaster, WanderIntention
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.realtime import DEFAULT_PRIORITY, quiet_gc, realtime_thread
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode, now_ns

SERVICE = "master"
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MasterSettings:
    seed: int = 1
    rate_hz: float = 1000.0
    command_every: int = 5
    state_every: int = 20
    operator: str = "wander"  # "wander" | "released"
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
    realtime_priority: int = DEFAULT_PRIORITY


def master_config(s: MasterSettings) -> MasterConfig:
    """The node's configuration of the settings (ValueError for bad tank figures)."""
    tank = None
    if s.tank:
        tank = TankConfig(initial=s.tank_initial, maximum=s.tank_maximum, floor=s.tank_floor,
                          ramp=s.tank_ramp, harvest=s.tank_harvest)
    return MasterConfig(rate_hz=s.rate_hz, force_timeout_s=s.force_timeout_s,
                        reproject=s.reproject, tank=tank)


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_settings(config, SERVICE, MasterSettings())
    node = MasterNode(master_config(s))
    node.feedback_enabled = s.feedback
    if s.operator == "released":
        operator = ReleasedMaster()
    else:
        intention = WanderIntention(np.random.default_rng(s.seed), speed=s.operator_speed)
        operator = HumanArm(ArmParams(acceptance=s.acceptance), intention,
                            node.config.velocity_scale)
    lock = threading.Lock()
    uav_xy = np.zeros(2)
    last_force_s = [-np.inf]

    def on_force(msg: pb.AssistiveForce) -> None:
        # freshness from the local time of receipt (see zenoh_node: clocks)
        received_s = zenoh_node.local_time_s()
        with lock:
            node.receive_force(messages.vector(msg.f_a_n), received_s)
            last_force_s[0] = received_s

    def on_uav(msg: pb.UavState) -> None:
        xy = messages.vector(msg.position_m)[:2]
        with lock:
            uav_xy[:] = xy

    zn = ZenohNode(SERVICE)
    try:
        cmd_pub = zn.publisher("command")
        state_pub = zn.publisher("state")
        zn.subscribe("estimator", "force", on_force, max_age_s=node.config.force_timeout_s)
        zn.subscribe("uav-sim", "state", on_uav)
        zn.ready()
        if s.realtime:
            refused = realtime_thread(s.realtime_priority)
            quiet_gc()
            _log.info("device loop: %s, collector quieted", refused or
                      f"SCHED_FIFO priority {s.realtime_priority}")
        loop = Periodic(s.rate_hz, zn.stop)
        t0 = time.time_ns()
        tick = 0
        stamp = now_ns()
        while not zn.stop.is_set():
            t = zenoh_node.local_time_s()
            dev = node.device
            with lock:
                xy = uav_xy.copy()
            f_h = operator.force(messages.seconds(stamp - t0), dev.x, dev.xd, xy)
            with lock:
                # the device model advances by a fixed tick: replay the ticks a late wake-up
                # skipped so that the simulated device stays on real time
                for _ in range(loop.skipped):
                    node.step(t, f_h)
                out = node.step(t, f_h)
            if tick % s.command_every == 0:
                cmd_pub.put(messages.velocity_command(cmd_pub.header(stamp), out.v_s))
            if tick % s.state_every == 0:
                fresh = t - last_force_s[0] <= node.config.force_timeout_s
                tank = node.tank
                state_pub.put(messages.master_state(
                    state_pub.header(stamp), dev.x, dev.xd, out.r_m, out.f_m,
                    feedback_enabled=node.feedback_enabled, force_fresh=bool(fresh),
                    tank_level=None if tank is None else tank.level,
                    coupling_energy=node.energy.coupling,
                    tank_available=0.0 if tank is None else tank.available))
            tick += 1
            stamp = loop.wait()
        _log.info("stopping after %d ticks (%d overruns); coupling energy into the master %.3e"
                  "%s", loop.ticks, loop.overruns, node.energy.coupling,
                  "" if node.tank is None else
                  f", tank {node.tank.level:.3e} of {node.tank.available:.3e} available")
    finally:
        zn.close()
    return 0
