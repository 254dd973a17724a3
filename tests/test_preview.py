"""The vehicle's JPEG preview for a thin link (services/preview): each raw image at most once,
at the service's rate, a valid CameraJpeg stamped with the exposure time; bad settings name
the field."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from activeteleop.protocol import codec, messages
from activeteleop.protocol.codec import HeaderStamper
from activeteleop.services.preview.service import Preview, PreviewSettings, check_settings


def raw(stamper: HeaderStamper, stamp_ns: int):
    pixels = np.zeros((48, 64, 3), np.uint8)
    pixels[10:20, 30:40] = (255, 0, 0)                   # a red square, in RGB order
    return messages.camera_image(stamper.header(stamp_ns), pixels, "rgb8")


def test_each_image_is_sent_once_as_a_jpeg_of_its_exposure():
    sent = []
    preview = Preview(PreviewSettings(quality=90, scale=0.5),
                      lambda stamp, data: sent.append(
                          messages.camera_jpeg(HeaderStamper("preview").header(stamp), data)))
    stamper = HeaderStamper("uav-sim")
    assert not preview.step()                            # nothing yet
    preview.on_image(raw(stamper, 5_000_000))
    assert preview.step() and not preview.step()         # once, not again
    preview.on_image(raw(stamper, 6_000_000))
    preview.on_image(raw(stamper, 7_000_000))            # the newest wins
    assert preview.step()
    assert [m.header.stamp_ns for m in sent] == [5_000_000, 7_000_000]
    msg = sent[0]
    assert codec.validate(msg) is None and msg.image.format == "jpeg"
    decoded = cv2.imdecode(np.frombuffer(msg.image.data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (24, 32, 3)                  # scale 0.5
    b, g, r = decoded[7, 17]                             # the square's centre, OpenCV's BGR
    assert r > 200 and g < 60 and b < 60
    assert preview.sent == 2 and preview.bytes == sum(len(m.image.data) for m in sent)


@pytest.mark.parametrize("field, value", [
    ("rate_hz", 0.0), ("rate_hz", 60.5), ("quality", 0), ("quality", 101), ("scale", 0.04),
    ("scale", 1.01)])
def test_a_bad_setting_names_its_field(field, value):
    with pytest.raises(ValueError, match=f"preview.{field} must be"):
        check_settings(PreviewSettings(**{field: value}))


def test_the_edges_of_the_settings_are_allowed():
    for s in (PreviewSettings(rate_hz=60.0, quality=1, scale=0.05),
              PreviewSettings(rate_hz=0.1, quality=100, scale=1.0)):
        assert check_settings(s) == s
