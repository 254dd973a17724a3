"""`activeteleop run preview`: the camera image as JPEG for the ground across a thin link.

Runs on the vehicle beside vision, which uses the raw image; the raw image never crosses the
link (protocol/access.py). Subscribes to ``uav-sim/camera/image``, and at ``rate_hz`` encodes
the newest image not yet sent (quality ``quality``, resized by ``scale``) and publishes it as
CameraJpeg on ``preview/image``, stamped with the raw image's exposure time, at the images'
low priority (keys.QOS), so that commands and forces overtake it on the link.

A 640x480 frame of the simulated ground at quality 60 is about 30 kB: 5 Hz is about
1.2 Mbit/s.
"""

from __future__ import annotations

import logging
import sys
import threading
from dataclasses import dataclass

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.common.jpeg import jpeg
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.settings import SettingsError, load_checked
from activeteleop.services.runtime.zenoh_node import ZenohNode

SERVICE = "preview"
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PreviewSettings:
    rate_hz: float = 5.0
    quality: int = 60
    scale: float = 1.0


def check_settings(s: PreviewSettings) -> PreviewSettings:
    if not 0.0 < s.rate_hz <= 60.0:
        raise ValueError(f"{SERVICE}.rate_hz must be in (0, 60], got {s.rate_hz}")
    if not 1 <= s.quality <= 100:
        raise ValueError(f"{SERVICE}.quality must be in 1..100, got {s.quality}")
    if not 0.05 <= s.scale <= 1.0:
        raise ValueError(f"{SERVICE}.scale must be in [0.05, 1], got {s.scale}")
    return s


class Preview:
    """The newest raw image, encoded and published at most once, at the service's rate."""

    def __init__(self, s: PreviewSettings, publish) -> None:
        self.s = s
        self.publish = publish
        self.lock = threading.Lock()
        self.newest: pb.CameraImage | None = None
        self.sent_seq: int | None = None
        self.sent = 0
        self.bytes = 0

    def on_image(self, msg: pb.CameraImage) -> None:
        with self.lock:
            self.newest = msg

    def step(self) -> bool:
        """Encode and publish the newest image if it was not sent yet; True if one was."""
        with self.lock:
            image = self.newest
        if image is None or image.header.seq == self.sent_seq:
            return False
        self.sent_seq = image.header.seq
        data = jpeg(image, self.s.quality, self.s.scale)
        if not data:
            return False
        self.publish(image.header.stamp_ns, data)
        self.sent += 1
        self.bytes += len(data)
        return True


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    try:
        s = load_checked(config, SERVICE, PreviewSettings(), check_settings)
    except SettingsError as exc:
        print(f"activeteleop run {SERVICE}: {exc}", file=sys.stderr, flush=True)
        return 2
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    try:
        pub = zn.publisher("image")
        preview = Preview(s, lambda stamp, data: pub.put(
            messages.camera_jpeg(pub.header(stamp), data)))
        zn.subscribe("uav-sim", "camera/image", preview.on_image)
        zn.ready()
        _log.info("JPEG previews at %g Hz, quality %d, scale %g", s.rate_hz, s.quality, s.scale)
        while not zn.stop.wait(1.0 / s.rate_hz):
            preview.step()
        _log.info("%d previews sent, %.0f kB on average", preview.sent,
                  preview.bytes / max(preview.sent, 1) / 1e3)
    finally:
        zn.close()
    return 0
