"""`activeteleop run vision`: ArUco bearings over Zenoh (a thin shell around VisionNode).

Waits for a CameraCalibration, then detects markers in the latest CameraImage (an image that
arrives while the previous one is processed replaces any image still waiting: the newest wins)
and publishes Bearings stamped with the image's own stamp. The detector uses the received
intrinsics K and distortion D. ``realtime`` (true): the whole process (its Zenoh threads too)
in SCHED_FIFO at ``realtime_priority`` (40, runtime/realtime.py's PERCEPTION) with the
collector quieted, where the system allows; the log says which.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.realtime import PERCEPTION, realtime_loop
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import ZenohNode
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.services.vision.detector import DetectorConfig, MarkerDetector, VisionNode

SERVICE = "vision"
_log = logging.getLogger(__name__)


#: Image encodings the detector takes (8-bit colour or grey).
DETECTABLE_ENCODINGS = ("rgb8", "mono8", "8UC1")


@dataclass(frozen=True)
class VisionSettings:
    dictionary: str = "DICT_4X4_250"
    realtime: bool = True
    realtime_priority: int = PERCEPTION


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_settings(config, SERVICE, VisionSettings())
    detector_config = DetectorConfig(dictionary=s.dictionary)
    cond = threading.Condition()
    latest: dict[str, object] = {}

    def on_image(msg: pb.CameraImage) -> None:
        with cond:
            latest["image"] = msg
            cond.notify()

    def on_calibration(msg: pb.CameraCalibration) -> None:
        with cond:
            latest["calibration"] = msg

    if s.realtime:      # before the session: its threads inherit the policy
        _log.info("process: %s", realtime_loop(s.realtime_priority))
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    node: VisionNode | None = None
    calibration_key: tuple | None = None
    skipped = 0
    try:
        pub = zn.publisher("bearings")
        zn.subscribe("uav-sim", "camera/calibration", on_calibration)
        zn.subscribe("uav-sim", "camera/image", on_image)
        zn.ready()
        while not zn.stop.is_set():
            with cond:
                if "image" not in latest:
                    cond.wait(0.1)
                image_msg = latest.pop("image", None)
                calibration = latest.get("calibration")
            if image_msg is None:
                continue
            if calibration is None:
                skipped += 1
                continue
            c = calibration.calibration
            if (c.width, c.height, tuple(c.K), tuple(c.D)) != calibration_key:
                calibration_key = (c.width, c.height, tuple(c.K), tuple(c.D))
                K, D = messages.intrinsics(calibration)
                hfov = math.degrees(2.0 * math.atan(0.5 * c.width / K[0, 0]))
                node = VisionNode(CameraConfig(width=c.width, height=c.height, hfov_deg=hfov),
                                  detector_config)
                node.detector = MarkerDetector(K, D if D.size else np.zeros(5), detector_config)
                _log.info("calibration %dx%d, f = %.1f px", c.width, c.height, K[0, 0])
            stamp = image_msg.header.stamp_ns
            image_key = zn.key("camera/image", "uav-sim")
            if image_msg.image.encoding not in DETECTABLE_ENCODINGS:
                zn.drops.drop(image_key, "invalid",
                              f"encoding {image_msg.image.encoding} not detectable")
                continue
            try:
                det = node.on_image(stamp, messages.image_array(image_msg))
            except Exception as exc:  # a valid message must never stop the service
                zn.drops.drop(image_key, "error", f"{type(exc).__name__}: {exc}")
                continue
            pub.put(messages.bearings(pub.header(stamp), det.ids, det.bearings,
                                      image_seq=image_msg.header.seq))
        _log.info("stopping: %s; %d images before a calibration",
                  node.stats if node else "no images", skipped)
    finally:
        zn.close()
    return 0
