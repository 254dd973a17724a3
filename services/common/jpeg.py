"""A camera image as JPEG (OpenCV): for the console's page and the preview across a thin link."""

from __future__ import annotations

import cv2

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb


def jpeg(msg: pb.CameraImage, quality: int, scale: float = 1.0) -> bytes:
    """The image as JPEG (mono or colour; RGB orders are converted for OpenCV), resized by
    `scale` (area interpolation) when it is below 1."""
    pixels = messages.image_array(msg)
    encoding = msg.image.encoding
    if pixels.dtype != "uint8":
        pixels = cv2.normalize(pixels, None, 0, 255, cv2.NORM_MINMAX).astype("uint8")
    if encoding == "rgb8":
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    elif encoding == "rgba8":
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGBA2BGR)
    elif encoding == "bgra8":
        pixels = cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR)
    if scale < 1.0:
        pixels = cv2.resize(pixels, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return data.tobytes() if ok else b""
