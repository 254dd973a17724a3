"""Frame sources of the camera service: what `source` names, OpenCV capture, pixel conversion.

`parse_source` reads the setting:

- ``"render"``: the SITL camera (service.py renders the marker world at the vehicle's
  reported position; `LatestState` holds that position);
- a device index (``"0"``) or a V4L2 device node (``"/dev/video0"``, or a symlink to one such
  as ``/dev/v4l/by-id/...``): a live camera, opened by index with OpenCV's V4L2 back end (the
  V4L2 back end of opencv-python-headless 5.1 cannot open a device by its path, only by index);
- a URL (``rtsp://``, ``http://``, ``udp://`` ...): a live network stream through FFmpeg,
  treated like a device (no end; retried when it stops);
- anything else: a video file (any container and codec FFmpeg reads, or an image sequence
  pattern such as ``frames/%04d.png``), relative paths taken from `base_dir` (the folder of the
  settings file).

`Capture` wraps cv2.VideoCapture for all but ``render``: open (SourceError naming the source
if it cannot), request width, height, fps and a pixel format (FOURCC) from a device, grab and
retrieve separately (a device is grabbed at its own rate and only the frames to publish are
decoded), and tell whether the source's pixel format is grey. OpenCV decodes to BGR even for a
grey source, so a grey pixel format (``GREY``, ``Y800``, ``Y16`` ...: CAP_PROP_FOURCC of a
device, CAP_PROP_CODEC_PIXEL_FORMAT of a file) is what marks a grey source.

`bus_pixels` converts a decoded frame to what the bus carries: ``rgb8`` (from BGR/BGRA) or
``mono8`` (one-channel frames, grey sources, or by request).
"""

from __future__ import annotations

import math
import os
import re
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

#: URL schemes opened as live network streams.
STREAM_SCHEMES = ("rtsp", "rtsps", "rtmp", "http", "https", "udp", "tcp", "srt", "rtp")
#: Pixel formats (FOURCC) of grey cameras and grey video.
GREY_FOURCCS = frozenset({"GREY", "Y800", "Y8", "Y16", "Y10", "Y12", "Y10B", "Y12B"})
#: Encodings the `encoding` setting may ask for ("auto": rgb8, or mono8 for grey sources).
ENCODINGS = ("auto", "rgb8", "mono8")
_DEVICE_NODE = re.compile(r"^/dev/video(\d+)$")
_URL = re.compile(r"^([a-zA-Z][a-zA-Z0-9+.-]*)://")


class SourceError(RuntimeError):
    """A source that cannot be opened or read (the message names it)."""


@dataclass(frozen=True)
class SourceSpec:
    """A parsed `source`: kind ("file", "device", "stream" or "render"), target (the file's
    path, the device node, the URL, or "render") and, for a device, its V4L2 index."""

    kind: str
    target: str
    index: int = -1

    @property
    def live(self) -> bool:
        """A device or stream: paced by the source, never ends, retried when it stops."""
        return self.kind in ("device", "stream")

    def describe(self) -> str:
        if self.kind == "device":
            node = f"/dev/video{self.index}"
            shown = self.target if self.target in (node, str(self.index)) else \
                f"{self.target} -> {node}"
            return f"V4L2 device {shown} (index {self.index})"
        if self.kind == "stream":
            return f"stream {self.target}"
        if self.kind == "render":
            return "rendered marker world (SITL camera)"
        return f"video file {self.target}"


def parse_source(text: str | int, base_dir: str | Path | None = None) -> SourceSpec:
    """The SourceSpec of a `source` setting (module doc); ValueError if it is empty or names
    a /dev node that is not a V4L2 video device."""
    if isinstance(text, bool) or not isinstance(text, str | int):
        raise ValueError(f"source must be a string, got {text!r}")
    if isinstance(text, int):
        if text < 0:
            raise ValueError(f"source: a device index must be >= 0, got {text}")
        return SourceSpec("device", str(text), text)
    text = text.strip()
    if not text:
        raise ValueError("source is empty: give a video file, a V4L2 device (/dev/video0 or "
                         "an index such as 0), a stream URL or \"render\"")
    if text == "render":
        return SourceSpec("render", "render")
    if text.isdigit():
        return SourceSpec("device", text, int(text))
    m = _URL.match(text)
    if m and m.group(1).lower() in STREAM_SCHEMES:
        return SourceSpec("stream", text)
    if text.startswith("/dev/"):
        node = os.path.realpath(text)
        found = _DEVICE_NODE.match(node)
        if not found:
            raise ValueError(f"source {text!r} is not a V4L2 video device (/dev/videoN)")
        return SourceSpec("device", text, int(found.group(1)))
    path = Path(text).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    return SourceSpec("file", str(path))


def fourcc_text(code: float) -> str:
    """The four characters of a FOURCC code as OpenCV reports it (a float), trailing spaces
    and NULs removed; "" for 0 or a non-number."""
    if not math.isfinite(code) or code <= 0:
        return ""
    raw = int(code).to_bytes(4, "little", signed=False) if int(code) < 2**32 else b""
    return raw.decode("latin-1").rstrip(" \0")


def is_grey_fourcc(code: float | str) -> bool:
    """Whether a FOURCC (code or text) is a grey pixel format."""
    text = code if isinstance(code, str) else fourcc_text(code)
    return text.strip().upper() in GREY_FOURCCS


def fourcc_code(text: str) -> int:
    """cv2.VideoWriter_fourcc of a FOURCC text of up to four characters (padded with spaces)."""
    if not 1 <= len(text) <= 4 or not text.isascii():
        raise ValueError(f"a FOURCC has 1 to 4 ASCII characters, got {text!r}")
    return cv2.VideoWriter_fourcc(*text.ljust(4))


def bus_pixels(frame: np.ndarray, encoding: str = "auto",
               grey_source: bool = False) -> tuple[np.ndarray, str]:
    """(pixels, encoding) of a frame as OpenCV decodes it (BGR (H, W, 3), BGRA (H, W, 4), or
    one channel (H, W) / (H, W, 1), uint8) for the bus: "rgb8" (H, W, 3) RGB or "mono8" (H, W).
    encoding "auto": mono8 for one-channel frames and grey sources, else rgb8; "rgb8" or
    "mono8" force it. ValueError for other depths or channel counts."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    frame = np.asarray(frame)
    if frame.dtype != np.uint8:
        raise ValueError(f"only 8-bit frames are supported, got {frame.dtype}")
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    if frame.ndim == 2:
        if encoding == "rgb8":
            return cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB), "rgb8"
        return np.ascontiguousarray(frame), "mono8"
    if frame.ndim != 3 or frame.shape[2] not in (3, 4):
        raise ValueError(f"a frame must have 1, 3 or 4 channels, got shape {frame.shape}")
    grey = encoding == "mono8" or (encoding == "auto" and grey_source)
    if frame.shape[2] == 4:
        code = cv2.COLOR_BGRA2GRAY if grey else cv2.COLOR_BGRA2RGB
    else:
        code = cv2.COLOR_BGR2GRAY if grey else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(frame, code), "mono8" if grey else "rgb8"


def valid_fps(fps: float) -> float | None:
    """fps if it is a plausible frame rate (0 < fps <= 1000), else None (OpenCV reports 0, NaN
    or nonsense for streams and image sequences)."""
    return float(fps) if math.isfinite(fps) and 0.0 < fps <= 1000.0 else None


class Capture:
    """cv2.VideoCapture of a file, device or stream (module doc). width, height, fps and fourcc
    are requested from a device (0 / "": its default) and ignored for files."""

    def __init__(self, spec: SourceSpec, *, width: int = 0, height: int = 0,
                 fps: float = 0.0, fourcc: str = "") -> None:
        if spec.kind == "render":
            raise ValueError("a rendered source has no capture")
        self.spec = spec
        self.width = int(width)
        self.height = int(height)
        self.fps_request = float(fps)
        self.fourcc = fourcc
        self._cap: cv2.VideoCapture | None = None
        #: What the opened source reports (0 / "" when unknown).
        self.fps = 0.0
        self.size = (0, 0)
        self.pixel_format = ""
        self.backend = ""

    @property
    def grey(self) -> bool:
        """Whether the source's pixel format is grey."""
        return is_grey_fourcc(self.pixel_format)

    def open(self) -> None:
        """Open (or reopen) the source; SourceError naming it if it cannot be opened."""
        self.close()
        spec = self.spec
        if spec.kind == "device":
            api = cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY
            cap = cv2.VideoCapture(spec.index, api)
        elif spec.kind == "stream":
            cap = cv2.VideoCapture(spec.target, cv2.CAP_FFMPEG)
        else:
            cap = cv2.VideoCapture(spec.target, cv2.CAP_ANY)
        if not cap.isOpened():
            cap.release()
            why = ""
            if spec.kind == "file" and "%" not in spec.target and not Path(spec.target).exists():
                why = ": no such file"
            elif spec.kind == "file":
                why = ": not a video OpenCV can decode"
            elif spec.kind == "device":
                why = ": no such device, busy, or not a capture device"
            raise SourceError(f"cannot open {spec.describe()}{why}")
        if spec.kind == "device":
            # order matters for V4L2: the pixel format first, then the size, then the rate
            if self.fourcc:
                cap.set(cv2.CAP_PROP_FOURCC, fourcc_code(self.fourcc))
            if self.width > 0:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            if self.height > 0:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
            if self.fps_request > 0:
                cap.set(cv2.CAP_PROP_FPS, self.fps_request)
        self._cap = cap
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0),
                     int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0))
        prop = cv2.CAP_PROP_FOURCC if spec.live else getattr(
            cv2, "CAP_PROP_CODEC_PIXEL_FORMAT", cv2.CAP_PROP_FOURCC)
        self.pixel_format = fourcc_text(float(cap.get(prop) or 0.0))
        try:
            self.backend = cap.getBackendName()
        except cv2.error:
            self.backend = "?"

    @property
    def opened(self) -> bool:
        return self._cap is not None

    def grab(self) -> bool:
        """Grab the next frame (blocks until a device delivers one); False at the end of a
        file or when a device or stream stops delivering."""
        return self._cap is not None and bool(self._cap.grab())

    def retrieve(self) -> np.ndarray | None:
        """Decode the frame grabbed last (BGR as OpenCV gives it), or None."""
        if self._cap is None:
            return None
        ok, frame = self._cap.retrieve()
        return frame if ok and frame is not None and frame.size else None

    def read(self) -> np.ndarray | None:
        """grab() then retrieve(): the next frame, or None."""
        return self.retrieve() if self.grab() else None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class LatestState:
    """The newest vehicle position received (thread-safe): `update` from the subscriber's
    thread, `take` from the render loop. A state stamped no later than the one held is
    ignored (out-of-order delivery), and `take` hands each state out once, so no two images
    carry the same stamp."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._position: np.ndarray | None = None
        self._stamp_ns = -1
        self._received_s = -math.inf
        self._taken_stamp_ns = -1

    def update(self, position: np.ndarray, stamp_ns: int, received_s: float) -> bool:
        """Hold position (world ENU, m) stamped stamp_ns, received at received_s (the local
        monotonic clock); False if it is not newer than the state held."""
        with self._lock:
            if stamp_ns <= self._stamp_ns:
                return False
            self._position = np.asarray(position, dtype=float).copy()
            self._stamp_ns = int(stamp_ns)
            self._received_s = float(received_s)
            return True

    def take(self, now_s: float, max_age_s: float) -> tuple[np.ndarray, int] | str:
        """(position, stamp_ns) of the newest state if it was received within max_age_s of
        now_s and not taken before; else why not: "none" (nothing received yet), "stale"
        (older than max_age_s) or "taken" (no new state since the last take)."""
        with self._lock:
            if self._position is None:
                return "none"
            if now_s - self._received_s > max_age_s:
                return "stale"
            if self._stamp_ns == self._taken_stamp_ns:
                return "taken"
            self._taken_stamp_ns = self._stamp_ns
            return self._position.copy(), self._stamp_ns
