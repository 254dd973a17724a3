"""`activeteleop run camera`: a real (or SITL) camera on the bus, in place of uav-sim's camera.

It publishes the simulator's camera messages on the simulator's keys, so the vision front end
runs unchanged: CameraImage on ``<vehicle>/uav-sim/camera/image`` and CameraCalibration on
``<vehicle>/uav-sim/camera/calibration`` (the key segment ``uav-sim`` names the vehicle role,
not the process; ZenohNode.publisher(topic, service="uav-sim")), with header.source
``camera``. Images are ``rgb8`` (OpenCV decodes to BGR: converted) or ``mono8`` for grey
sources (sources.bus_pixels).

Sources (``source``, sources.parse_source):

- a video file: played at ``rate_hz`` (0: the file's own fps, 30 if it reports none), each
  frame stamped with the time it is published; with ``loop`` it starts over at the end,
  without it the service ends with code 0 after the last frame;
- a V4L2 device (``/dev/video0`` or an index ``"0"``) or a stream URL: every frame is grabbed
  as the device delivers it and stamped with its capture time on the bus clock (the time
  grab() returned: the end of the frame's transfer, within a frame period of its exposure);
  ``rate_hz`` > 0 publishes at most that often (the frames in between are grabbed but not
  decoded, so the published ones are never stale in the driver's queue) and requests that
  rate from the device; ``width``/``height`` (and ``fourcc``, e.g. "MJPG") are requested from
  it. A device that stops delivering is logged and reopened every RETRY_S until it delivers
  again;
- ``render``: the SITL camera, as Gazebo renders for PX4 SITL. The marker world of the
  simulator (by ``renderer``, uav-sim's: the ray caster or pybullet; the features of
  uav_sim.service.features with ``world_seed``, ``n_features``, ``half_width``, marker i is
  feature i) is rendered by the simulator's downward camera
  (uav_sim.service.camera_config: 320 x 240 unless ``width``/``height`` say otherwise,
  ``hfov_deg`` 90) at the position of the newest ``uav-sim/state`` (UavState, from the
  simulator or from a MAVLink bridge), at ``rate_hz`` (0: 15 Hz), each image stamped with the
  stamp of the state it was rendered at (the exposure time of that pose). With no state yet,
  or the newest one received more than STATE_MAX_AGE_S ago, nothing is published (logged once
  per outage); a state is rendered at most once. The true features are published on
  ``uav-sim/truth`` (FeatureTruth) at uav_sim.service.TRUTH_HZ, as the simulator does, so a
  stack with a MAVLink vehicle emulator in place of uav-sim still gets images consistent with
  the vehicle's motion and its ground truth. Do not run it beside uav-sim: both would publish
  on the same keys.

Calibration (``calibration``, calibration.load_calibration; required for every source but
``render``, whose calibration is the ideal pinhole it renders with): OpenCV FileStorage
YAML/XML, ROS camera_info YAML or a simple JSON. It is checked for the size of the first
frame: a different size is an error (exit code 2) unless ``scale_calibration = true`` scales
K (same aspect ratio only). The CameraCalibration is published just before the first image,
then at ``publish_calibration_hz`` (0: with every image, as uav-sim does), stamped like the
image it precedes.

Relative paths in ``source`` and ``calibration`` are taken from the folder of the settings
file. The liveliness token is declared once the source is open. A source that cannot be
opened, a bad settings or calibration file, and a frame size that does not fit the
calibration are errors that end the service with code 2 and a message naming the cause.

Settings (TOML table ``[camera]``, see settings.load_settings; every value is checked and a
bad one is an error naming its field): ``source``, ``calibration``, ``scale_calibration``
(false), ``rate_hz`` (0), ``loop`` (false), ``width``, ``height`` (0: the device's default;
render: 320 x 240), ``fourcc`` (""), ``encoding`` ("auto", "rgb8" or "mono8"),
``publish_calibration_hz`` (1), and for ``render`` ``world_seed``, ``n_features``,
``half_width``, ``hfov_deg``, ``renderer`` (uav-sim's defaults).
"""

from __future__ import annotations

import logging
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.codec import MAX_IMAGE_SIDE
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.camera.calibration import (
    Calibration,
    fit_to_image,
    load_calibration,
    pinhole,
)
from activeteleop.services.camera.sources import (
    ENCODINGS,
    Capture,
    LatestState,
    SourceError,
    SourceSpec,
    bus_pixels,
    fourcc_code,
    parse_source,
    valid_fps,
)
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode
from activeteleop.services.uav_sim.marker_scene import RENDERERS, open_world
from activeteleop.services.uav_sim.service import (
    TRUTH_HZ,
    UavSimSettings,
    camera_config,
    features,
)

SERVICE = "camera"
#: The service whose keys the images go out on (the vehicle role that vision listens to).
ROLE = "uav-sim"
#: render: a UavState received longer ago than this is not rendered (s).
STATE_MAX_AGE_S = 0.5
#: render: the rate when rate_hz is 0 (Hz), the simulator's camera_hz.
RENDER_RATE_HZ = UavSimSettings.camera_hz
#: A file that reports no frame rate is played at this rate when rate_hz is 0 (Hz).
DEFAULT_FILE_FPS = 30.0
#: A device or stream that stopped delivering is reopened this often (s).
RETRY_S = 1.0
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CameraSettings:
    """The service's settings (module doc); `check_settings` validates a loaded instance."""

    source: str | int = ""   # a device path or file, or a device index
    calibration: str = ""
    scale_calibration: bool = False
    rate_hz: float = 0.0
    loop: bool = False
    width: int = 0
    height: int = 0
    fourcc: str = ""
    encoding: str = "auto"
    publish_calibration_hz: float = 1.0
    world_seed: int = UavSimSettings.world_seed
    n_features: int = UavSimSettings.n_features
    half_width: float = UavSimSettings.half_width
    hfov_deg: float = UavSimSettings.hfov_deg
    renderer: str = UavSimSettings.renderer


def check_settings(s: CameraSettings) -> CameraSettings:
    """s with a device index as a string, or ValueError naming the first bad field (the types
    were checked by settings.load_settings; these are the ranges and formats)."""

    def fail(name: str, expected: str) -> None:
        raise ValueError(f"{SERVICE}.{name} must be {expected}, got {getattr(s, name)!r}")

    changes: dict[str, Any] = {}
    if isinstance(s.source, int):
        changes["source"] = str(s.source)
    for name in ("rate_hz", "publish_calibration_hz"):
        if getattr(s, name) < 0:
            fail(name, "at least 0")
    for name in ("width", "height"):
        if not 0 <= getattr(s, name) <= MAX_IMAGE_SIDE:
            fail(name, f"in 0..{MAX_IMAGE_SIDE} (0: the default)")
    if s.fourcc:
        try:
            fourcc_code(s.fourcc)
        except ValueError:
            fail("fourcc", "empty or 1 to 4 ASCII characters such as \"MJPG\"")
    if s.encoding not in ENCODINGS:
        fail("encoding", f"one of {', '.join(ENCODINGS)}")
    if s.n_features < 1:
        fail("n_features", "at least 1")
    if not s.half_width > 0:
        fail("half_width", "positive")
    if not 0 < s.hfov_deg < 180:
        fail("hfov_deg", "in (0, 180) degrees")
    if s.renderer not in RENDERERS:
        fail("renderer", f"one of {', '.join(RENDERERS)}")
    return replace(s, **changes)


@dataclass(frozen=True)
class CameraSetup:
    """What `load` makes of a settings file: the checked settings, the parsed source and the
    calibration (None for render, whose calibration follows from its camera)."""

    settings: CameraSettings
    source: SourceSpec
    calibration: Calibration | None


def load(config: str | Path | None) -> CameraSetup:
    """The settings of a TOML file (None: the defaults, which name no source), checked, with
    the source parsed and the calibration loaded (relative paths from the file's folder);
    ValueError naming the file and the field if anything is wrong."""
    s = load_settings(config, SERVICE, CameraSettings())
    prefix = f"{config}: " if config is not None else ""
    base = Path(config).resolve().parent if config is not None else None
    try:
        s = check_settings(s)
        spec = parse_source(s.source, base)
    except ValueError as exc:
        text = str(exc)
        if not text.startswith(f"{SERVICE}."):
            text = f"{SERVICE}.{text}"
        raise ValueError(f"{prefix}{text}") from None
    if spec.kind == "render":
        if s.calibration:
            raise ValueError(f"{prefix}{SERVICE}.calibration: not used with source = "
                             f"\"render\" (its calibration is the ideal pinhole it renders "
                             f"with); remove it")
        return CameraSetup(s, spec, None)
    if not s.calibration:
        raise ValueError(f"{prefix}{SERVICE}.calibration: a calibration file is required for "
                         f"{spec.describe()} (OpenCV YAML/XML, ROS camera_info YAML or JSON)")
    path = Path(s.calibration).expanduser()
    if not path.is_absolute() and base is not None:
        path = base / path
    return CameraSetup(s, spec, load_calibration(path))


class ImageOutput:
    """The two publishers of the camera (image and calibration, on ROLE's keys) and the
    calibration's fitting and schedule: `publish` checks the frame size against the
    calibration (CalibrationMismatchError if it does not fit), sends the calibration when due and
    then the image, both stamped stamp_ns."""

    def __init__(self, zn: ZenohNode, calibration: Calibration, scale: bool,
                 calibration_hz: float) -> None:
        self.image_pub = zn.publisher("camera/image", service=ROLE)
        self.calibration_pub = zn.publisher("camera/calibration", service=ROLE)
        self.base = calibration
        self.scale = scale
        self.calibration_period_s = 1.0 / calibration_hz if calibration_hz > 0 else 0.0
        self.calibration: Calibration | None = None
        self._next_calibration_s = -math.inf
        self.images = 0

    def publish(self, pixels: np.ndarray, encoding: str, stamp_ns: int) -> None:
        h, w = pixels.shape[:2]
        cal = self.calibration
        if cal is None or (cal.width, cal.height) != (w, h):
            cal = self.calibration = fit_to_image(self.base, w, h, self.scale)
            _log.info("images %dx%d %s; calibration %r", w, h, encoding, cal)
        now_s = zenoh_node.local_time_s()
        if now_s >= self._next_calibration_s:
            self._next_calibration_s = now_s + self.calibration_period_s
            p = self.calibration_pub
            p.put(cal.message(p.header(stamp_ns)))
        p = self.image_pub
        if p.put(messages.camera_image(p.header(stamp_ns), pixels, encoding)):
            self.images += 1


def _error(text: str) -> int:
    """Print why the service cannot go on (stderr, one line) and return its exit code, 2."""
    print(f"activeteleop run camera: {text}", file=sys.stderr, flush=True)
    return 2


def run_file(s: CameraSettings, cap: Capture, zn: ZenohNode, out: ImageOutput) -> int:
    """Play an opened video file until its end (code 0), or forever with `loop`."""
    rate = s.rate_hz or valid_fps(cap.fps)
    if rate is None:
        _log.warning("%s reports no frame rate (%r): playing at %.0f Hz (set rate_hz)",
                     cap.spec.describe(), cap.fps, DEFAULT_FILE_FPS)
        rate = DEFAULT_FILE_FPS
    _log.info("playing %s (%s, %dx%d, %s, %.3g fps) at %.3g Hz%s", cap.spec.describe(),
              cap.backend, *cap.size, cap.pixel_format or "?", cap.fps, rate,
              ", looping" if s.loop else "")
    frame = cap.read()
    if frame is None:
        return _error(f"{cap.spec.describe()} holds no frame OpenCV can decode")
    ticker = Periodic(rate, zn.stop)
    played = loops = 0
    while not zn.stop.is_set():
        pixels, encoding = bus_pixels(frame, s.encoding, cap.grey)  # before the tick: on time
        stamp = ticker.wait()
        if zn.stop.is_set():
            break
        out.publish(pixels, encoding, stamp)
        played += 1
        frame = cap.read()
        if frame is None:
            if not s.loop:
                _log.info("end of %s after %d frames", cap.spec.describe(), played)
                break
            loops += 1
            cap.open()
            frame = cap.read()
            if frame is None:
                return _error(f"{cap.spec.describe()}: no frame after starting over")
    _log.info("published %d images (%d loops, %d late ticks)", out.images, loops,
              ticker.overruns)
    return 0


def run_live(s: CameraSettings, cap: Capture, zn: ZenohNode, out: ImageOutput) -> int:
    """Publish a device's or stream's frames until SIGINT/SIGTERM, reopening it when it stops
    delivering."""
    _log.info("capturing %s (%s, %dx%d, %s, %.3g fps reported)%s", cap.spec.describe(),
              cap.backend, *cap.size, cap.pixel_format or "?", cap.fps,
              f", publishing at most {s.rate_hz:.3g} Hz" if s.rate_hz else "")
    if s.loop:
        _log.warning("loop applies to files only: ignored for %s", cap.spec.describe())
    period_s = 1.0 / s.rate_hz if s.rate_hz > 0 else 0.0
    next_s = -math.inf
    grabbed = outages = 0
    while not zn.stop.is_set():
        frame = None
        if cap.grab():
            stamp = zenoh_node.now_ns()  # the capture time on the bus clock
            grabbed += 1
            now_s = zenoh_node.local_time_s()
            if now_s < next_s:
                continue  # grabbed, not decoded: the next published frame is a fresh one
            frame = cap.retrieve()
        if frame is None:
            outages += 1
            _log.warning("%s stopped delivering frames; reopening it every %.1f s",
                         cap.spec.describe(), RETRY_S)
            cap.close()
            while not zn.stop.wait(RETRY_S):
                try:
                    cap.open()
                except SourceError as exc:
                    _log.debug("%s", exc)
                    continue
                _log.info("%s delivers again (%dx%d)", cap.spec.describe(), *cap.size)
                break
            continue
        # the next deadline one period on; a source late by more than a period restarts
        # the schedule (no burst to catch up)
        next_s = next_s + period_s if now_s - next_s < period_s else now_s + period_s
        pixels, encoding = bus_pixels(frame, s.encoding, cap.grey)
        out.publish(pixels, encoding, stamp)
    _log.info("published %d of %d frames grabbed (%d outages)", out.images, grabbed, outages)
    return 0


def run_capture(setup: CameraSetup) -> int:
    """The file, device and stream sources: open, announce, publish (module doc)."""
    s, spec = setup.settings, setup.source
    assert setup.calibration is not None
    cap = Capture(spec, width=s.width, height=s.height, fps=s.rate_hz, fourcc=s.fourcc)
    try:
        cap.open()
    except SourceError as exc:
        return _error(str(exc))
    zn = ZenohNode(SERVICE)
    zn.serve_settings(setup.settings)
    try:
        out = ImageOutput(zn, setup.calibration, s.scale_calibration, s.publish_calibration_hz)
        zn.ready()
        run = run_live if spec.live else run_file
        try:
            return run(s, cap, zn, out)
        except ValueError as exc:  # CalibrationMismatchError, or frames the bus cannot carry
            return _error(str(exc))
    finally:
        cap.close()
        zn.close()


def run_render(setup: CameraSetup) -> int:
    """The SITL camera: render the marker world at the newest UavState (module doc)."""
    s = setup.settings

    sim = replace(UavSimSettings(), world_seed=s.world_seed, n_features=s.n_features,
                  half_width=s.half_width, width=s.width or UavSimSettings.width,
                  height=s.height or UavSimSettings.height, hfov_deg=s.hfov_deg)
    cam = camera_config(sim)
    true_features = features(sim)
    truth_ids = np.arange(len(true_features))
    try:
        scene = open_world(s.renderer, true_features)
    except ValueError as exc:
        return _error(f"cannot build the rendered world: {exc}")
    latest = LatestState()

    def on_state(msg: pb.UavState) -> None:
        latest.update(messages.vector(msg.position_m), msg.header.stamp_ns,
                      zenoh_node.local_time_s())

    zn = ZenohNode(SERVICE)
    zn.serve_settings(setup.settings)
    try:
        out = ImageOutput(zn, pinhole(cam, f"the rendered {cam.width}x{cam.height} pinhole"),
                          False, s.publish_calibration_hz)
        truth_pub = zn.publisher("truth", service=ROLE)
        zn.subscribe(ROLE, "state", on_state, max_age_s=STATE_MAX_AGE_S)
        zn.ready()
        rate = s.rate_hz or RENDER_RATE_HZ
        _log.info("rendering %d features at %dx%d, %.0f deg HFOV, %.3g Hz, at the newest %s",
                  len(true_features), cam.width, cam.height, cam.hfov_deg, rate,
                  zn.key("state", ROLE))
        ticker = Periodic(rate, zn.stop)
        truth_period_s = 1.0 / TRUTH_HZ
        next_truth_s = -math.inf
        waiting: str | None = None
        while not zn.stop.is_set():
            now_ns = ticker.wait()
            if zn.stop.is_set():
                break
            now_s = zenoh_node.local_time_s()
            if now_s >= next_truth_s:
                next_truth_s = now_s + truth_period_s
                truth_pub.put(messages.feature_truth(truth_pub.header(now_ns), truth_ids,
                                                     true_features))
            got = latest.take(now_s, STATE_MAX_AGE_S)
            if isinstance(got, str):
                if got != "taken" and got != waiting:
                    waiting = got
                    _log.warning("%s: not publishing images until a fresh one arrives",
                                 "no UavState received yet" if got == "none" else
                                 f"the newest UavState is older than {STATE_MAX_AGE_S} s")
                continue
            if waiting is not None:
                _log.info("UavState fresh: publishing images again")
                waiting = None
            position, stamp = got
            out.publish(scene.render(position, cam), "rgb8", stamp)
        _log.info("published %d images (%d late ticks)", out.images, ticker.overruns)
    finally:
        zn.close()
        scene.close()
    return 0


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    try:
        setup = load(config)
    except (ValueError, OSError) as exc:
        return _error(str(exc))
    if setup.source.kind == "render":
        return run_render(setup)
    return run_capture(setup)
