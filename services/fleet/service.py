"""`activeteleop run group`: group teleoperation over Zenoh (a thin shell around GroupNode).

Runs on the ground beside a master that runs under the vehicle id keys.FLEET with
``force_from = "group"`` and ``state_from = "group"``. For every VelocityCommand on
``fleet/master/command`` (the group velocity v_g) it sends each vehicle its v_i on
``<vehicle>/master/command`` (to the vehicle it is the master). For every vehicle's
AssistiveForce it sends the group force on ``fleet/group/force``, stamped with that image's
stamp (the master's 200 ms time-out counts from the exposure), and at `state_hz` the group
centre's UavState on ``fleet/group/state`` (the leader's in the modes "follow" and "hold").
Settings, table ``[group]``: the vehicles in formation order, line abreast `spacing_m` apart
along `line_axis` ("north" or "east"), the formation layer's gains, the force's gain and limit,
the time-outs, the `mode` and its `leader` (group.py).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.estimator.node import EstimatorConfig
from activeteleop.services.fleet import formation
from activeteleop.services.fleet.formation import FormationConfig
from activeteleop.services.fleet.group import GroupConfig, GroupNode
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.settings import load_checked
from activeteleop.services.runtime.zenoh_node import ZenohNode

SERVICE = "group"
_log = logging.getLogger(__name__)
AXES = {"north": (0.0, 1.0), "east": (1.0, 0.0)}
_ESTIMATOR = EstimatorConfig()


@dataclass(frozen=True)
class GroupSettings:
    vehicles: tuple[str, ...] = ("uav1", "uav2", "uav3")
    spacing_m: float = 24.0
    line_axis: str = "north"
    stiffness: float = FormationConfig.stiffness
    damping: float = FormationConfig.damping
    repulsion: float = FormationConfig.repulsion
    separation_m: float = FormationConfig.separation_m
    max_correction: float = FormationConfig.max_correction
    command_hz: float = 200.0
    gain: float = _ESTIMATOR.gain * _ESTIMATOR.force_scale
    force_limit: float = _ESTIMATOR.force_limit
    state_timeout_s: float = 0.5
    force_timeout_s: float = 0.2
    state_hz: float = 50.0
    altitude_m: float = 32.0
    mode: str = "group"         # group.MODES: "group", "follow" or "hold"
    leader: str = ""            # the vehicle the operator flies in follow and hold (the first)


def group_config(s: GroupSettings) -> GroupConfig:
    """The node's configuration (ValueError naming the bad setting)."""
    if s.line_axis not in AXES:
        raise ValueError(f"{SERVICE}.line_axis must be one of {', '.join(AXES)}, got "
                         f"{s.line_axis!r}")
    for v in s.vehicles:
        if not keys.is_name(v) or v == keys.FLEET:
            raise ValueError(f"{SERVICE}.vehicles: {v!r} is not a vehicle id")
    for name in ("spacing_m", "command_hz", "gain", "force_limit", "state_timeout_s",
                 "force_timeout_s", "state_hz"):
        if not getattr(s, name) > 0:
            raise ValueError(f"{SERVICE}.{name} must be > 0, got {getattr(s, name)!r}")
    offsets = formation.line_abreast(len(s.vehicles), s.spacing_m, AXES[s.line_axis])
    layer = FormationConfig(stiffness=s.stiffness, damping=s.damping, repulsion=s.repulsion,
                            separation_m=s.separation_m, max_correction=s.max_correction,
                            dt=1.0 / s.command_hz)
    try:
        return GroupConfig(vehicles=tuple(s.vehicles), offsets=tuple(map(tuple, offsets)),
                           formation=layer, gain=s.gain, force_limit=s.force_limit,
                           state_timeout_s=s.state_timeout_s, force_timeout_s=s.force_timeout_s,
                           mode=s.mode, leader=s.leader)
    except ValueError as exc:
        raise ValueError(f"{SERVICE}: {exc}") from None


def check_settings(s: GroupSettings) -> GroupSettings:
    group_config(s)
    return s


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_checked(config, SERVICE, GroupSettings(), check_settings)
    node = GroupNode(group_config(s))
    lock = threading.Lock()
    zn = ZenohNode(SERVICE, vehicle=keys.FLEET)
    zn.serve_settings(s)
    try:
        force_pub = zn.publisher("force")
        state_pub = zn.publisher("state")
        # to each vehicle the group is its master
        commands = {v: zn.publisher("command", service="master", vehicle=v) for v in s.vehicles}
        held: set[str] = set()

        def on_command(msg: pb.VelocityCommand) -> None:
            stamp = msg.header.stamp_ns
            with lock:
                out = node.on_command(messages.seconds(stamp), messages.vector(msg.v_s_mps))
                now_held = set(node.held)
            for v, v_i in out.items():
                pub = commands[v]
                pub.put(messages.velocity_command(pub.header(stamp), v_i))
            if now_held != held:
                if now_held - held:
                    _log.warning("no fresh state from %s: holding it (zero command)",
                                 ", ".join(sorted(now_held - held)))
                if held - now_held:
                    _log.info("state from %s again: back in formation",
                              ", ".join(sorted(held - now_held)))
                held.clear()
                held.update(now_held)

        def on_force(vehicle: str):
            def handler(msg: pb.AssistiveForce) -> None:
                stamp = msg.header.stamp_ns
                with lock:
                    f_a = node.on_force(vehicle, messages.seconds(stamp),
                                        messages.vector(msg.j_bar_mps), msg.features_in_view)
                    j_g, in_view = node.j_bar, node.in_view
                if f_a is not None:
                    force_pub.put(messages.assistive_force(force_pub.header(stamp), f_a, j_g,
                                                           in_view))
            return handler

        def on_state(vehicle: str):
            def handler(msg: pb.UavState) -> None:
                with lock:
                    node.on_state(vehicle, messages.seconds(msg.header.stamp_ns),
                                  messages.vector(msg.position_m))
            return handler

        for v in s.vehicles:     # the positions at the layer's rate, not the simulator's
            zn.subscribe("uav-sim", "state", on_state(v), vehicle=v,
                         min_interval_s=0.9 / s.command_hz)
            zn.subscribe("estimator", "force", on_force(v), vehicle=v)
        zn.subscribe("master", "command", on_command)
        zn.ready()
        _log.info("%d vehicles (%s) line abreast %g m apart along %s", len(s.vehicles),
                  ", ".join(s.vehicles), s.spacing_m, s.line_axis)
        while not zn.stop.wait(1.0 / s.state_hz):
            now = zenoh_node.now_ns()
            with lock:
                centre = node.centre(messages.seconds(now))
                v_g = node.v_g.copy()
            if centre is not None:
                state_pub.put(messages.uav_state(state_pub.header(now), centre, v_g,
                                                 s.altitude_m, hovering=not np.any(v_g)))
        _log.info("stopping; commands sent: %s", {v: p.sent for v, p in commands.items()})
    finally:
        zn.close()
    return 0

