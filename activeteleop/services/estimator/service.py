"""`activeteleop run estimator`: Alg. 1 over Zenoh (a thin shell around EstimatorNode).

Velocity samples and GPS fixes are buffered with their stamps; for each Bearings message (stamp
T, the image's stamp) every buffered sample stamped at or before T is fed to the node in stamp
order, then `on_frame(T, ...)`: the velocity averaged per image is the one measured up to that
image. Samples later than T wait for the next image. The master's VelocityCommand is the v_s of
(12). Publishes the AssistiveForce of every image (stamped with the image's stamp, so the
master's 200 ms time-out counts from the exposure) and the FeatureMap at `map_hz`.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import codec, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.zenoh_node import ZenohNode

SERVICE = "estimator"
_log = logging.getLogger(__name__)
#: Most samples buffered waiting for an image (a stalled camera): the oldest go first.
MAX_BUFFER = 20000


@dataclass(frozen=True)
class EstimatorSettings:
    gain: float = 1.0
    map_hz: float = 2.0


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = zenoh_node.load_settings(config, SERVICE, EstimatorSettings())
    node = EstimatorNode(EstimatorConfig(gain=s.gain))
    cond = threading.Condition()
    samples: list[tuple[int, int, str, np.ndarray]] = []  # heap of (stamp, n, kind, value)
    frames: list[pb.Bearings] = []
    order = itertools.count()

    def buffer(kind: str, stamp_ns: int, value: np.ndarray) -> None:
        """Keep a velocity or GPS sample until the image it precedes (oldest dropped first)."""
        with cond:
            heapq.heappush(samples, (stamp_ns, next(order), kind, value))
            if len(samples) > MAX_BUFFER:
                heapq.heappop(samples)

    def on_velocity(msg: pb.VelocityMeasurement) -> None:
        buffer("v", msg.header.stamp_ns, messages.vector(msg.velocity_mps))

    def on_gps(msg: pb.GpsFix) -> None:
        buffer("gps", msg.header.stamp_ns, messages.vector(msg.position_m))

    def on_command(msg: pb.VelocityCommand) -> None:
        with cond:
            node.on_command(messages.seconds(msg.header.stamp_ns), messages.vector(msg.v_s_mps))

    def on_bearings(msg: pb.Bearings) -> None:
        with cond:
            frames.append(msg)
            cond.notify()

    zn = ZenohNode(SERVICE)
    try:
        force_pub = zn.publisher("force")
        map_pub = zn.publisher("map")
        zn.subscribe("uav-sim", "velocity", on_velocity)
        zn.subscribe("uav-sim", "gps", on_gps)
        zn.subscribe("master", "command", on_command)
        zn.subscribe("vision", "bearings", on_bearings)
        zn.ready()
        next_map = time.monotonic()
        last_stamp = -1
        while not zn.stop.is_set():
            with cond:
                if not frames:
                    cond.wait(0.1)
                batch, frames[:] = list(frames), []
            for msg in sorted(batch, key=lambda m: m.header.stamp_ns):
                stamp = msg.header.stamp_ns
                if stamp <= last_stamp:  # out of order or repeated image: skip
                    continue
                last_stamp = stamp
                with cond:
                    while samples and samples[0][0] <= stamp:
                        t_ns, _, kind, value = heapq.heappop(samples)
                        if kind == "v":
                            node.on_velocity(messages.seconds(t_ns), value)
                        else:
                            node.on_gps(messages.seconds(t_ns), value)
                    ids, bearings = messages.bearings_arrays(msg)
                    out = node.on_frame(messages.seconds(stamp), ids, bearings)
                force_pub.put(messages.assistive_force(force_pub.header(stamp), out.f_a,
                                                       out.j_bar, ids.size))
            if time.monotonic() >= next_map and len(node.map):
                next_map = time.monotonic() + 1.0 / s.map_hz
                publish_map(node, map_pub)
        _log.info("stopping with %d features in the map", len(node.map))
    finally:
        zn.close()
    return 0


def feature_map_message(node: EstimatorNode, header: pb.Header) -> pb.FeatureMap | None:
    """The node's map as a FeatureMap; None if it is empty, its covariance cannot be mapped
    to the world frame, or the message does not validate."""
    fmap = node.map
    n = len(fmap)
    if not n:
        return None
    try:
        ids, positions, covariances = fmap.world_estimate()
    except np.linalg.LinAlgError:
        return None
    msg = messages.feature_map(header, ids, positions, covariances, fmap.tracked[:n],
                               fmap.x[:n, 3], fmap.P[:n, 3, 3], fmap.reinit_counts["neighbours"],
                               fmap.reinit_counts["gps"])
    return msg if codec.validate(msg) is None else None


def publish_map(node: EstimatorNode, pub: zenoh_node.Publisher) -> None:
    msg = feature_map_message(node, pub.header(zenoh_node.now_ns()))
    if msg is not None:
        pub.put(msg)
