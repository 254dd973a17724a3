"""`activeteleop run uav-sim`: the simulated UAV over Zenoh (a thin shell around UAV and its world).

One real-time loop at `step_hz` (200 Hz): integrate (8) over the elapsed time, apply the latest
received VelocityCommand (its stamp is the command time: with none newer than 500 ms the UAV
hovers), publish one velocity sample per tick with its covariance N_v (every sample is
published, so the estimator averages them per image as in the lockstep runtime, with N_v / n),
UavState every tick, a GPS fix at `gps_hz` and, at `camera_hz`, the rendered downward camera
image (the marker world of marker_scene.py, `width` x `height`, by `renderer`: "raycast", the
exact ray caster, or "pybullet", its TinyRenderer reference; rendered off the loop by
render_worker.py at the pose and stamp of the tick that asked for it) with its
CameraCalibration, and the true features (FeatureTruth, the ground truth of recordings and of
the Foxglove scene) at TRUTH_HZ.
The UAV starts at rest over (`start_x`, `start_y`) (m, world ENU; default the origin), so that
the UAVs of several simulators on one bus (one per vehicle id) start apart.
The features are `world.feature_cluster(default_rng(world_seed), n_features, half_width)` with
ids 0..N-1 (`features()` rebuilds them for a test's ground truth). ``realtime`` (true): the
loop's thread in SCHED_FIFO at ``realtime_priority`` (45, below the master's loop) and the
collector quieted, as the master does, and the camera's render thread at ``render_priority``
(38, below vision and the estimator; 0: normal) (services/runtime/realtime.py; logged where
refused).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import state_dir, zenoh_node
from activeteleop.services.runtime.realtime import SIM_LOOP, SIM_RENDER, realtime_loop
from activeteleop.services.runtime.settings import load_checked
from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.services.uav_sim.kinematics import UAV, UAVConfig
from activeteleop.services.uav_sim.marker_scene import RENDERERS, open_world
from activeteleop.services.uav_sim.render_worker import RenderWorker

SERVICE = "uav-sim"
TRUTH_HZ = 1.0
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UavSimSettings:
    seed: int = 1          # sensor noise
    world_seed: int = 7    # feature layout
    n_features: int = 25
    half_width: float = 20.0
    step_hz: float = 200.0
    gps_hz: float = 10.0
    camera_hz: float = 15.0
    width: int = 320
    height: int = 240
    hfov_deg: float = 90.0
    realtime: bool = True
    realtime_priority: int = SIM_LOOP
    render_priority: int = SIM_RENDER
    renderer: str = "raycast"       # or "pybullet" (marker_scene.RENDERERS)
    start_x: float = 0.0            # initial horizontal position (m, world ENU)
    start_y: float = 0.0


def check_settings(s: UavSimSettings) -> UavSimSettings:
    """s, or ValueError naming the first bad field (the types were checked on loading)."""
    if s.renderer not in RENDERERS:
        raise ValueError(f"{SERVICE}.renderer must be one of {', '.join(RENDERERS)}, got "
                         f"{s.renderer!r}")
    for name in ("step_hz", "gps_hz", "camera_hz"):
        if not getattr(s, name) > 0:
            raise ValueError(f"{SERVICE}.{name} must be > 0, got {getattr(s, name)!r}")
    if not 0 < s.hfov_deg < 180:      # as the camera service's: a pinhole's field of view
        raise ValueError(f"{SERVICE}.hfov_deg must be in (0, 180) degrees, got {s.hfov_deg!r}")
    for name in ("width", "height"):
        if getattr(s, name) < 1:
            raise ValueError(f"{SERVICE}.{name} must be at least 1, got {getattr(s, name)!r}")
    for name in ("start_x", "start_y"):
        if not math.isfinite(getattr(s, name)):
            raise ValueError(f"{SERVICE}.{name} must be a finite number, got "
                             f"{getattr(s, name)!r}")
    return s


def make_uav(s: UavSimSettings) -> UAV:
    """The kinematic UAV of these settings, at rest over (start_x, start_y)."""
    return UAV(UAVConfig(), np.random.default_rng(s.seed), xy0=(s.start_x, s.start_y))


def features(s: UavSimSettings) -> np.ndarray:
    """The true features (N, 3) of these settings (ids 0..N-1)."""
    return world.feature_cluster(np.random.default_rng(s.world_seed), s.n_features, s.half_width)


def camera_config(s: UavSimSettings) -> CameraConfig:
    return CameraConfig(width=s.width, height=s.height, hfov_deg=s.hfov_deg)


#: How often the vehicle's position is saved for a restart (s).
SAVE_PERIOD_S = 0.1


def resumed_position(s: UavSimSettings, saved: Path | None) -> UavSimSettings:
    """s, or for a launcher's restart s with the position the killed instance saved: the
    simulated vehicle is the world, and a crash of its process does not move it."""
    if saved is None or not state_dir.restarted():
        return s
    value = state_dir.read_json(saved)
    try:
        x, y = (float(v) for v in value["xy"])
    except (TypeError, KeyError, ValueError):
        return s
    if not (math.isfinite(x) and math.isfinite(y)):
        return s
    _log.warning("restarted: the vehicle goes on from (%.2f, %.2f), where it was", x, y)
    return replace(s, start_x=x, start_y=y)


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_checked(config, SERVICE, UavSimSettings(), check_settings)
    saved = state_dir.path(f"{SERVICE}-{zenoh_node.vehicle_id()}.json")
    s = resumed_position(s, saved)
    uav = make_uav(s)
    cam = camera_config(s)
    K, D = cam.intrinsics()
    scene = open_world(s.renderer, features(s))  # marker i is feature i
    lock = threading.Lock()
    pending: list[tuple[np.ndarray, float]] = []

    def on_command(msg: pb.VelocityCommand) -> None:
        # freshness from the local time of receipt (see zenoh_node: clocks)
        with lock:
            pending[:] = [(messages.vector(msg.v_s_mps), zenoh_node.local_time_s())]

    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    camera: RenderWorker | None = None
    try:
        pubs = {t: zn.publisher(t) for t in
                ("state", "gps", "velocity", "camera/image", "camera/calibration", "truth")}
        zn.subscribe("master", "command", on_command,
                     max_age_s=uav.config.command_timeout_s)
        image_pub = pubs["camera/image"]

        def publish_image(pixels: np.ndarray, stamp_ns: int) -> None:
            image_pub.put(messages.camera_image(image_pub.header(stamp_ns), pixels, "rgb8"))

        camera = RenderWorker(lambda position: scene.render(position, cam), publish_image,
                              priority=s.render_priority if s.realtime else 0).start()
        zn.ready()                  # its status thread, before the loop goes real-time
        if s.realtime:              # the loop's thread only: the others exist already
            _log.info("loop: %s", realtime_loop(s.realtime_priority))
        loop = Periodic(s.step_hz, zn.stop)
        # GPS and camera on their own deadlines (bus time), not tick counts: a tick that the
        # rendering makes late does not slow them down
        gps_period, cam_period = round(1e9 / s.gps_hz), round(1e9 / s.camera_hz)
        truth_period = round(1e9 / TRUTH_HZ)
        true_features = features(s)
        truth_ids = np.arange(len(true_features))
        stamp = zenoh_node.now_ns()
        next_gps = next_cam = next_truth = stamp
        last = next_save = zenoh_node.local_time_s()
        while not zn.stop.is_set():
            t = zenoh_node.local_time_s()
            uav.step(t, t - last)
            last = t
            with lock:
                cmd = pending.pop() if pending else None
            if cmd is not None and cmd[1] >= t - uav.config.command_timeout_s:
                uav.command(*cmd)
            hovering = not np.any(uav.velocity)
            p = pubs["state"]
            p.put(messages.uav_state(p.header(stamp), uav.xy, uav.velocity,
                                     uav.config.altitude, hovering=hovering))
            p = pubs["velocity"]
            p.put(messages.velocity_measurement(p.header(stamp), uav.measure_velocity(),
                                                uav.config.velocity_cov))
            if stamp >= next_gps:
                next_gps = max(next_gps + gps_period, stamp - gps_period)
                p = pubs["gps"]
                p.put(messages.gps_fix(p.header(stamp), uav.measure_gps(), uav.config.gps_cov))
            if stamp >= next_truth:
                next_truth = max(next_truth + truth_period, stamp - truth_period)
                p = pubs["truth"]
                p.put(messages.feature_truth(p.header(stamp), truth_ids, true_features))
            if stamp >= next_cam:
                next_cam = max(next_cam + cam_period, stamp - cam_period)
                p = pubs["camera/calibration"]
                p.put(messages.camera_calibration(p.header(stamp), cam.width, cam.height,
                                                  K[0, 0], K[1, 1], K[0, 2], K[1, 2], D))
                camera.request(uav.position, stamp)
            if saved is not None and t >= next_save:
                next_save = t + SAVE_PERIOD_S
                state_dir.write_json(saved, {"xy": uav.xy.tolist(), "stamp_ns": stamp})
            stamp = loop.wait()
        _log.info("stopping after %d ticks (%d overruns); %d images rendered, %d poses "
                  "replaced by a newer one before their render", loop.ticks, loop.overruns,
                  camera.rendered, camera.replaced)
    finally:
        if camera is not None:
            camera.close()
        zn.close()
        scene.close()
    return 0
