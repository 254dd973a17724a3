"""`activeteleop run estimator`: Alg. 1 over Zenoh (a thin shell around EstimatorNode).

Velocity samples, GPS fixes and Bearings frames go through an InputBuffer (input_buffer.py):
a frame stamped T (the image's stamp) is processed once a velocity sample stamped after T has
arrived, or `max_sample_wait_s` after it arrived, and then every buffered sample stamped at or
before T is fed to the node in stamp order before `on_frame(T, ...)`, and so is every master
VelocityCommand (the v_s of (12) and the navigation filter's input) stamped before T: the
velocity averaged per image is the one measured up to that image, whatever order the keys
arrived in. Samples later than T wait for the next image. Publishes the AssistiveForce of every
image (stamped with the image's stamp, so the master's 200 ms time-out counts from the exposure)
and, at `map_hz`, the FeatureMap stamped with the last image it was updated with.
``realtime`` (true): the whole process (its Zenoh threads too) in SCHED_FIFO at
``realtime_priority`` (40, runtime/realtime.py's PERCEPTION) with the collector quieted, where
the system allows; the log says which.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from activeteleop.protocol import codec, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.estimator import checkpoint
from activeteleop.services.estimator.input_buffer import InputBuffer
from activeteleop.services.estimator.navigation import NavigationConfig
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
from activeteleop.services.runtime import zenoh_config, zenoh_node
from activeteleop.services.runtime.realtime import PERCEPTION, realtime_loop
from activeteleop.services.runtime.settings import SettingsError, load_settings
from activeteleop.services.runtime.zenoh_node import ZenohNode

SERVICE = "estimator"
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EstimatorSettings:
    """velocity_input, tracking_std, tracking_time_s: EstimatorConfig's and NavigationConfig's
    (how closely the vehicle flies the commanded velocity; docs/models.md). checkpoint_s: how
    often the map and the navigation filter are checkpointed into the run's folder (0: never;
    checkpoint.py)."""

    gain: float = 1.0
    map_hz: float = 2.0
    max_sample_wait_s: float = 0.05
    velocity_input: Literal["navigation", "measured"] = "navigation"
    tracking_std: float = NavigationConfig.tracking_std
    tracking_time_s: float = NavigationConfig.tracking_time_s
    realtime: bool = True
    realtime_priority: int = PERCEPTION
    checkpoint_s: float = 1.0


def estimator_config(s: EstimatorSettings) -> EstimatorConfig:
    """The node's configuration from the service's settings (ValueError naming a bad one)."""
    navigation = NavigationConfig(tracking_std=s.tracking_std, tracking_time_s=s.tracking_time_s)
    return EstimatorConfig(gain=s.gain, velocity_input=s.velocity_input, navigation=navigation)


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_settings(config, SERVICE, EstimatorSettings())
    try:
        node = EstimatorNode(estimator_config(s))
    except ValueError as exc:
        raise SettingsError(f"{config}: [{SERVICE}] {exc}") from None
    cond = threading.Condition()
    feed = {"v": node.on_velocity, "gps": node.on_gps, "cmd": node.on_command}
    inputs = InputBuffer(max_wait_s=s.max_sample_wait_s)

    def on_velocity(msg: pb.VelocityMeasurement) -> None:
        with cond:
            inputs.add_sample("v", msg.header.stamp_ns, messages.vector(msg.velocity_mps))
            if inputs.pending_frames:
                cond.notify()

    def on_gps(msg: pb.GpsFix) -> None:
        with cond:
            inputs.add_sample("gps", msg.header.stamp_ns, messages.vector(msg.position_m))

    def on_command(msg: pb.VelocityCommand) -> None:
        with cond:
            inputs.add_sample("cmd", msg.header.stamp_ns, messages.vector(msg.v_s_mps))
            if inputs.pending_frames:
                cond.notify()

    def on_bearings(msg: pb.Bearings) -> None:
        with cond:
            inputs.add_frame(msg.header.stamp_ns, msg, zenoh_node.local_time_s())
            cond.notify()

    if s.realtime:      # before the session: its threads inherit the policy
        _log.info("process: %s", realtime_loop(s.realtime_priority))
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    checkpointer = resume_from_checkpoint(node, s, zn.vehicle)
    try:
        force_pub = zn.publisher("force")
        map_pub = zn.publisher("map")
        # one subscriber: velocity and GPS reach the buffer in the order they were published
        zn.subscribe_topics("uav-sim", {"velocity": on_velocity, "gps": on_gps})
        zn.subscribe("master", "command", on_command)
        zn.subscribe("vision", "bearings", on_bearings)
        zn.ready()
        next_map = next_checkpoint = time.monotonic()
        while not zn.stop.is_set():
            with cond:
                releases = inputs.release(zenoh_node.local_time_s())
                if not releases:
                    deadline = inputs.next_deadline()
                    wait = 0.1 if deadline is None else deadline - zenoh_node.local_time_s()
                    cond.wait(min(0.1, max(wait, 0.0005)))
                    continue
                outputs = []
                for r in releases:
                    for stamp_ns, kind, value in r.samples:
                        feed[kind](messages.seconds(stamp_ns), value)
                    ids, bearings = messages.bearings_arrays(r.message)
                    out = node.on_frame(messages.seconds(r.stamp_ns), ids, bearings)
                    outputs.append((r.stamp_ns, out, ids.size))
                    if node.relocation is not None:
                        T, cov_T, moved = node.relocation
                        node.relocation = None
                        _log.warning("relocated by %d features: the camera moved %.2f m since "
                                     "the checkpoint (+-%.2f m)", moved.size,
                                     float(np.linalg.norm(T)),
                                     float(np.sqrt(np.trace(cov_T))))
            for stamp, out, n_view in outputs:
                force_pub.put(messages.assistive_force(force_pub.header(stamp), out.f_a,
                                                       out.j_bar, n_view))
            if time.monotonic() >= next_map and len(node.map) and inputs.last_released_ns >= 0:
                next_map = time.monotonic() + 1.0 / s.map_hz
                with cond:
                    publish_map(node, map_pub, inputs.last_released_ns)
            if checkpointer is not None and time.monotonic() >= next_checkpoint:
                next_checkpoint = time.monotonic() + s.checkpoint_s
                with cond:
                    state = node.checkpoint()
                checkpointer.offer(state)
        _log.info("stopping with %d features in the map; %d frames released on time-out "
                  "(their velocity samples or commands incomplete within %.0f ms), %d skipped "
                  "(out of order), %d samples late (after their frame: %s), %d dropped "
                  "(buffer full)",
                  len(node.map), inputs.timed_out, 1e3 * s.max_sample_wait_s, inputs.skipped,
                  inputs.late_samples, inputs.late_by_kind, inputs.dropped_samples)
    finally:
        if checkpointer is not None:
            checkpointer.close()
            _log.info("%d checkpoints written to %s (%.2f ms each)", checkpointer.written,
                      checkpointer.path, 1e3 * checkpointer.seconds / max(checkpointer.written, 1))
        zn.close()
    return 0


def resume_from_checkpoint(node: EstimatorNode, s: EstimatorSettings, vehicle: str
                           ) -> checkpoint.Checkpointer | None:
    """The checkpoints of this run's folder (ACTIVETELEOP_STATE_DIR; none without it or with
    checkpoint_s 0): the node resumed from the last one if there is one (an unreadable one is
    logged and left), and the Checkpointer that writes the next ones."""
    folder = os.environ.get(zenoh_config.ENV_STATE_DIR)
    if not folder or not s.checkpoint_s > 0:
        return None
    path = checkpoint.path_for(folder, vehicle)
    try:
        saved = checkpoint.read(path)
        if saved is not None:
            node.resume(saved)
            age = time.time() - path.stat().st_mtime
            _log.warning("resumed from the checkpoint %s of %.1f s ago: %d features, relocated "
                         "at the first image by those in view", path, age, len(node.map))
    except (ValueError, KeyError) as exc:
        _log.error("checkpoint %s not used, starting with an empty map: %s", path, exc)
    return checkpoint.Checkpointer(path)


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


def publish_map(node: EstimatorNode, pub: zenoh_node.Publisher, image_stamp_ns: int) -> None:
    """The map, stamped with the last image it was updated with (the FeatureMap contract)."""
    msg = feature_map_message(node, pub.header(image_stamp_ns))
    if msg is not None:
        pub.put(msg)
