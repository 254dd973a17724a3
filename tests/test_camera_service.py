"""The camera service (services/camera): calibration files, frame sources, and the service as a
real process on loopback Zenoh, playing a video file and rendering the SITL camera."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.camera import service
from activeteleop.services.camera.calibration import (
    Calibration,
    CalibrationMismatchError,
    fit_to_image,
    load_calibration,
    pinhole,
)
from activeteleop.services.camera.sources import (
    Capture,
    LatestState,
    SourceSpec,
    bus_pixels,
    fourcc_text,
    is_grey_fourcc,
    parse_source,
)
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.services.vision.detector import MarkerDetector, VisionNode
from activeteleop.services.vision.service import DETECTABLE_ENCODINGS

ROOT = Path(__file__).resolve().parents[1]
V = "camtest"

# ---- calibration files ---------------------------------------------------------------------

OPENCV_YAML = """%YAML:1.0
---
calibration_time: "Mon Jan  1 12:00:00 2024"
nframes: 12
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 1.
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ {K} ]
distortion_coefficients: !!opencv-matrix
   rows: {nd}
   cols: 1
   dt: d
   data: [ {D} ]
avg_reprojection_error: 0.31
"""

ROS_YAML = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [{K}]
distortion_model: {model}
distortion_coefficients:
  rows: 1
  cols: {nd}
  data: [{D}]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [530, 0, 318.5, 0, 0, 531, 241.25, 0, 0, 0, 1, 0]
"""

K9 = [530.0, 0.0, 318.5, 0.0, 531.0, 241.25, 0.0, 0.0, 1.0]
D5 = [-0.29, 0.1, 1e-3, -2e-4, 0.01]


def _csv(values) -> str:
    return ", ".join(repr(float(v)) for v in values)


def _opencv_yaml(path: Path, K=K9, D=D5) -> Path:
    path.write_text(OPENCV_YAML.format(K=_csv(K), D=_csv(D), nd=len(D)))
    return path


def _ros_yaml(path: Path, K=K9, D=D5, model="plumb_bob") -> Path:
    path.write_text(ROS_YAML.format(K=_csv(K), D=_csv(D), nd=len(D), model=model))
    return path


def _json(path: Path, **fields) -> Path:
    data = {"width": 640, "height": 480, "K": K9, "D": D5, "distortion_model": "plumb_bob"}
    data.update(fields)
    path.write_text(json.dumps({k: v for k, v in data.items() if v is not None}))
    return path


def _assert_k9_d5(cal: Calibration) -> None:
    assert (cal.width, cal.height) == (640, 480)
    np.testing.assert_array_equal(cal.K.ravel(), K9)
    np.testing.assert_array_equal(cal.D, D5)
    assert cal.distortion_model == "plumb_bob"


def test_opencv_calibration_sample_yaml(tmp_path):
    cal = load_calibration(_opencv_yaml(tmp_path / "calib.yaml"))
    _assert_k9_d5(cal)
    assert "calib.yaml (OpenCV)" in cal.origin
    assert (cal.fx, cal.fy, cal.cx, cal.cy) == (530.0, 531.0, 318.5, 241.25)


def test_opencv_xml_as_filestorage_writes_it(tmp_path):
    path = tmp_path / "calib.xml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array(K9).reshape(3, 3))
    fs.write("distortion_coefficients", np.array(D5).reshape(5, 1))
    fs.release()
    assert "<opencv_storage>" in path.read_text()
    _assert_k9_d5(load_calibration(path))


def test_ros_camera_info_yaml(tmp_path):
    cal = load_calibration(_ros_yaml(tmp_path / "ost.yaml"))
    _assert_k9_d5(cal)
    assert "ROS camera_info" in cal.origin
    cal8 = load_calibration(_ros_yaml(tmp_path / "r8.yaml", D=[0.1] * 8,
                                      model="rational_polynomial"))
    assert cal8.distortion_model == "rational_polynomial" and cal8.D.size == 8


def test_simple_json(tmp_path):
    _assert_k9_d5(load_calibration(_json(tmp_path / "cal.json")))
    nested = load_calibration(_json(tmp_path / "n.json", K=np.reshape(K9, (3, 3)).tolist(),
                                    distortion_model=None))
    _assert_k9_d5(nested)  # model inferred from 5 coefficients
    none = load_calibration(_json(tmp_path / "z.json", D=[], distortion_model=None))
    assert none.D.size == 0 and none.distortion_model == ""


def test_the_calibration_message_is_what_vision_reads(tmp_path):
    cal = load_calibration(_ros_yaml(tmp_path / "ost.yaml"))
    msg = cal.message(codec.HeaderStamper("camera").header(123))
    assert codec.validate(msg) is None
    K, D = messages.intrinsics(msg)
    np.testing.assert_array_equal(K, cal.K)
    np.testing.assert_array_equal(D, cal.D)


@pytest.mark.parametrize(("name", "write", "expected"), [
    # OpenCV YAML: a 3x3 header over 6 values
    ("calib.yaml",
     lambda p: p.write_text(OPENCV_YAML.format(K=_csv(K9[:6]), D=_csv(D5), nd=5)),
     "calib.yaml: camera_matrix must have 9 values, got 6"),
    ("calib.yaml", lambda p: _opencv_yaml(p, D=[0.1, 0.2, 0.3]),
     "calib.yaml: distortion_coefficients must have 0, 4, 5, 8, 12 or 14 values, got 3"),
    ("calib.yaml", lambda p: p.write_text(OPENCV_YAML.replace("image_height: 480\n", "")
                                          .format(K=_csv(K9), D=_csv(D5), nd=5)),
     "calib.yaml: image_height is missing"),
    # OpenCV XML
    ("calib.xml", lambda p: p.write_text(
        '<?xml version="1.0"?>\n<opencv_storage>\n<image_width>640</image_width>\n'
        '<image_height>480</image_height>\n<distortion_coefficients type_id="opencv-matrix">'
        '<rows>5</rows><cols>1</cols><dt>d</dt><data>0 0 0 0 0</data>'
        '</distortion_coefficients>\n</opencv_storage>\n'),
     "calib.xml: camera_matrix is missing"),
    # ROS camera_info
    ("ost.yaml", lambda p: _ros_yaml(p, D=D5[:4]),
     "ost.yaml: distortion_coefficients.data must have 5 values for distortion_model "
     "'plumb_bob', got 4"),
    ("ost.yaml", lambda p: _ros_yaml(p, D=D5[:4], model="equidistant"),
     "ost.yaml: distortion_model 'equidistant' (fisheye) is not supported"),
    ("ost.yaml", lambda p: _ros_yaml(p, K=K9[:6]),
     "ost.yaml: camera_matrix.data must have 9 values, got 6"),
    # JSON
    ("cal.json", lambda p: _json(p, K=K9[:6]), "cal.json: K must have 9 values, got 6"),
    ("cal.json", lambda p: _json(p, D=None), "cal.json: D is missing"),
    ("cal.json", lambda p: _json(p, width="640"), "cal.json: width must be a whole number"),
    ("cal.json", lambda p: _json(p, distortion_model="pinhole"),
     "cal.json: distortion_model must be one of"),
    ("cal.json", lambda p: p.write_text("{not json"), "cal.json: not valid JSON"),
])
def test_a_bad_calibration_file_names_the_file_and_the_field(tmp_path, name, write, expected):
    path = tmp_path / name
    write(path)
    with pytest.raises(ValueError) as info:
        load_calibration(path)
    assert str(info.value).startswith(str(path)), info.value
    assert expected in str(info.value)


@pytest.mark.parametrize(("K", "expected"), [
    ([530, 2.0, 318.5, 0, 531, 241.25, 0, 0, 1], "has a skew of 2.0"),
    ([530, 0, 318.5, 0, 531, 241.25, 0, 0, 2], "is not an intrinsic matrix"),
    ([-530, 0, 318.5, 0, 531, 241.25, 0, 0, 1], "fx and fy must be positive"),
    ([530, 0, 241.25, 0, 531, 700.0, 0, 0, 1], "lies outside the 640x480 image"),
])
def test_the_camera_matrix_must_be_a_skew_free_intrinsic_matrix(tmp_path, K, expected):
    with pytest.raises(ValueError, match=expected):
        load_calibration(_json(tmp_path / "cal.json", K=K))


def test_distortion_models_follow_opencv_from_the_coefficient_count(tmp_path):
    four = load_calibration(_opencv_yaml(tmp_path / "a.yaml", D=D5[:4]))
    assert four.distortion_model == "plumb_bob" and four.D.tolist() == D5[:4] + [0.0]
    eight = load_calibration(_opencv_yaml(tmp_path / "b.yaml", D=[0.1] * 8))
    assert eight.distortion_model == "rational_polynomial"
    fourteen = load_calibration(_opencv_yaml(tmp_path / "c.yaml", D=[0.1] * 8 + [0.0] * 6))
    assert fourteen.distortion_model == "rational_polynomial" and fourteen.D.size == 8
    with pytest.raises(ValueError, match="thin-prism or tilt"):
        load_calibration(_opencv_yaml(tmp_path / "d.yaml", D=[0.1] * 14))


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(ValueError, match="unknown calibration format '.txt'"):
        load_calibration(tmp_path / "calib.txt")
    with pytest.raises(ValueError, match="nope.yaml: no such calibration file"):
        load_calibration(tmp_path / "nope.yaml")
    bad = tmp_path / "garbage.yaml"
    bad.write_text("::: [[[ not yaml\n\t{")
    with pytest.raises(ValueError, match="garbage.yaml: not a readable"):
        load_calibration(bad)


def test_scale_calibration(tmp_path):
    cal = load_calibration(_json(tmp_path / "cal.json"))
    assert fit_to_image(cal, 640, 480, scale=False) is cal
    half = fit_to_image(cal, 320, 240, scale=True)
    assert (half.width, half.height) == (320, 240)
    assert (half.fx, half.fy) == (265.0, 265.5)
    # pixel centres at integers: u' = (u + 0.5) s - 0.5
    assert (half.cx, half.cy) == ((318.5 + 0.5) / 2 - 0.5, (241.25 + 0.5) / 2 - 0.5)
    np.testing.assert_array_equal(half.D, cal.D)
    # the same ray lands on the scaled pixel: project a point with both
    p = np.array([0.3, -0.2, 1.0])
    u, v = (cal.K @ p)[:2]
    u2, v2 = (half.K @ p)[:2]
    assert (u2, v2) == pytest.approx(((u + 0.5) / 2 - 0.5, (v + 0.5) / 2 - 0.5))
    assert codec.validate(half.message(codec.HeaderStamper("camera").header(1))) is None
    with pytest.raises(CalibrationMismatchError) as info:
        fit_to_image(cal, 320, 240, scale=False)
    text = str(info.value)
    assert "320x240" in text and "640x480" in text and "scale_calibration = true" in text
    assert "cal.json" in text
    with pytest.raises(CalibrationMismatchError, match="aspect ratio differs"):
        fit_to_image(cal, 1280, 720, scale=True)  # a crop, not a scaling


# ---- sources -------------------------------------------------------------------------------

def test_parse_source(tmp_path):
    assert parse_source("render") == SourceSpec("render", "render")
    assert parse_source("0") == SourceSpec("device", "0", 0)
    assert parse_source(2) == SourceSpec("device", "2", 2)
    assert parse_source("/dev/video3") == SourceSpec("device", "/dev/video3", 3)
    assert parse_source(" rtsp://127.0.0.1:8554/cam ").kind == "stream"
    assert parse_source("flight.avi", tmp_path) == SourceSpec("file",
                                                              str(tmp_path / "flight.avi"))
    assert parse_source("/abs/flight.mp4", tmp_path).target == "/abs/flight.mp4"
    assert parse_source("0").live and not parse_source("a.avi").live
    with pytest.raises(ValueError, match="not a V4L2 video device"):
        parse_source("/dev/null")
    with pytest.raises(ValueError, match="source is empty"):
        parse_source("  ")


def test_bus_pixels_convert_opencv_bgr_to_rgb8_and_grey_to_mono8():
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 20, 30
    rgb, enc = bus_pixels(bgr)
    assert enc == "rgb8" and rgb[0, 0].tolist() == [30, 20, 10]
    grey, enc = bus_pixels(bgr, grey_source=True)
    assert enc == "mono8" and grey.shape == (4, 6)
    assert bus_pixels(bgr, "mono8")[1] == "mono8"
    one = np.full((4, 6), 7, np.uint8)
    assert bus_pixels(one)[1] == "mono8" and bus_pixels(one[:, :, None])[0].shape == (4, 6)
    assert bus_pixels(one, "rgb8")[0].shape == (4, 6, 3)
    bgra = np.concatenate([bgr, np.full((4, 6, 1), 255, np.uint8)], axis=2)
    assert bus_pixels(bgra)[0][0, 0].tolist() == [30, 20, 10]
    with pytest.raises(ValueError, match="8-bit"):
        bus_pixels(np.zeros((4, 6), np.uint16))
    for pixels, enc in (bus_pixels(bgr), bus_pixels(one)):
        msg = messages.camera_image(codec.HeaderStamper("camera").header(5), pixels, enc)
        assert codec.validate(msg) is None and enc in DETECTABLE_ENCODINGS


def test_fourcc_and_grey_pixel_formats():
    assert fourcc_text(float(cv2.VideoWriter_fourcc(*"MJPG"))) == "MJPG"
    assert fourcc_text(0.0) == "" and fourcc_text(float("nan")) == ""
    assert is_grey_fourcc("Y800") and is_grey_fourcc(float(cv2.VideoWriter_fourcc(*"GREY")))
    assert is_grey_fourcc(float(cv2.VideoWriter_fourcc(*"Y16 ")))
    assert not is_grey_fourcc("YUYV") and not is_grey_fourcc("MJPG")


def test_a_grey_video_file_is_a_grey_source(tmp_path):
    """FFV1 written from grey frames decodes (as BGR) with the Y800 pixel format: mono8."""
    path = tmp_path / "grey.mkv"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (32, 24),
                             isColor=False)
    assert writer.isOpened()
    for i in range(3):
        writer.write(np.full((24, 32), 50 + 10 * i, np.uint8))
    writer.release()
    cap = Capture(parse_source(str(path)))
    cap.open()
    try:
        assert cap.grey and cap.size == (32, 24) and cap.fps == 10.0
        frames = [cap.read() for _ in range(4)]
    finally:
        cap.close()
    assert frames[3] is None  # the end
    for i, frame in enumerate(frames[:3]):
        assert frame.shape == (24, 32, 3)  # OpenCV's BGR
        pixels, enc = bus_pixels(frame, "auto", cap.grey)
        assert enc == "mono8" and pixels.shape == (24, 32) and np.all(pixels == 50 + 10 * i)


def test_latest_state_hands_out_each_fresh_state_once():
    s = LatestState()
    assert s.take(10.0, 0.5) == "none"
    assert s.update(np.array([1.0, 2.0, 32.0]), 1000, received_s=10.0)
    got = s.take(10.2, 0.5)
    assert got[1] == 1000 and got[0].tolist() == [1.0, 2.0, 32.0]
    assert s.take(10.3, 0.5) == "taken"
    assert not s.update(np.zeros(3), 999, received_s=10.3)  # out of order: ignored
    assert s.update(np.zeros(3), 2000, received_s=10.3)
    assert s.take(10.9, 0.5) == "stale"  # received 0.6 s ago
    assert s.update(np.ones(3), 3000, received_s=11.0)
    assert s.take(11.1, 0.5)[1] == 3000


class _FakeDevice:
    """A Capture stand-in for run_live: grab() follows `script` (True: a frame, False: the
    device stops delivering), open() fails `failures` times then succeeds; at the end of the
    script it stops the service."""

    spec = SourceSpec("device", "/dev/video9", 9)
    backend, size, pixel_format, fps, grey = "FAKE", (8, 6), "YUYV", 30.0, False

    def __init__(self, script, failures, stop):
        self.script, self.failures, self.stop = list(script), failures, stop
        self.grabbed = self.retrieved = self.opens = self.closes = 0

    def grab(self):
        if not self.script:
            self.stop.set()
            return False
        self.grabbed += 1
        return self.script.pop(0)

    def retrieve(self):
        self.retrieved += 1
        return np.full((6, 8, 3), self.grabbed, np.uint8)

    def open(self):
        self.opens += 1
        if self.failures:
            self.failures -= 1
            raise service.SourceError("cannot open V4L2 device /dev/video9 (index 9)")

    def close(self):
        self.closes += 1


class _FakeOutput:
    def __init__(self):
        self.published, self.images = [], 0

    def publish(self, pixels, encoding, stamp_ns):
        self.published.append((int(pixels[0, 0, 0]), encoding, stamp_ns))
        self.images += 1


@pytest.mark.parametrize("rate_hz", [0.0, 1.0])
def test_a_device_that_stops_delivering_is_reopened(monkeypatch, caplog, rate_hz):
    from types import SimpleNamespace

    monkeypatch.setattr(service, "RETRY_S", 0.01)
    zn = SimpleNamespace(stop=threading.Event())
    cap = _FakeDevice([True, True, False, True, True, True], failures=2, stop=zn.stop)
    out = _FakeOutput()
    settings = service.check_settings(service.CameraSettings(source="/dev/video9",
                                                             rate_hz=rate_hz))
    t0 = time.time_ns()
    with caplog.at_level("INFO"):
        assert service.run_live(settings, cap, zn, out) == 0
    assert cap.opens == 3 and cap.closes == 2  # 2 failed reopenings, then it delivers again
    assert "stopped delivering frames" in caplog.text and "delivers again" in caplog.text
    assert all(enc == "rgb8" and stamp >= t0 for _, enc, stamp in out.published)
    if rate_hz == 0:  # every frame, as the device delivers them
        assert [v for v, _, _ in out.published] == [1, 2, 4, 5, 6]
    else:  # at most 1 Hz: the first frame; the rest are grabbed, never decoded
        assert [v for v, _, _ in out.published] == [1] and cap.retrieved == 1


# ---- settings ------------------------------------------------------------------------------

def _toml(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def test_settings_are_checked_field_by_field(tmp_path):
    _json(tmp_path / "cal.json")
    cases = [
        ('[camera]\nsource = "v.avi"\ncalibration = "cal.json"\nrate_hz = "x"\n',
         "camera.rate_hz: expected a number, got a string ('x')"),
        ('[camera]\nsource = "v.avi"\ncalibration = "cal.json"\nloop = 1\n',
         "camera.loop: expected true or false, got an integer (1)"),
        ('[camera]\nsource = "v.avi"\ncalibration = "cal.json"\nencoding = "bgr8"\n',
         "camera.encoding must be one of auto, rgb8, mono8"),
        ('[camera]\nsource = "v.avi"\ncalibration = "cal.json"\nfourcc = "MJPEG"\n',
         "camera.fourcc must be"),
        ('[camera]\nsource = "v.avi"\ncalibration = "cal.json"\nrate = 3\n',
         "camera: unknown key 'rate' (the settings of camera: source, "),
        ('[camera]\nsource = "v.avi"\n', "camera.calibration: a calibration file is required"),
        ('[camera]\nsource = "render"\ncalibration = "cal.json"\n',
         "camera.calibration: not used with source = \"render\""),
        ('[camera]\ncalibration = "cal.json"\n', "camera.source is empty"),
        ('[camera]\nsource = "/dev/null"\ncalibration = "cal.json"\n',
         "camera.source '/dev/null' is not a V4L2 video device"),
        ('[camera]\nsource = "v.avi"\ncalibration = "other.json"\n',
         "other.json: no such calibration file"),
    ]
    for text, expected in cases:
        config = _toml(tmp_path / "cam.toml", text)
        with pytest.raises(ValueError) as info:
            service.load(config)
        assert expected in str(info.value), (text, str(info.value))
        assert "cam.toml" in str(info.value) or "other.json" in str(info.value)


def test_settings_paths_are_relative_to_the_settings_file(tmp_path):
    (tmp_path / "deploy").mkdir()
    _json(tmp_path / "deploy" / "cal.json")
    config = _toml(tmp_path / "deploy" / "cam.toml",
                   '[camera]\nsource = "flight.avi"\ncalibration = "cal.json"\nrate_hz = 10\n'
                   'scale_calibration = true\n')
    setup = service.load(config)
    assert setup.source == SourceSpec("file", str(tmp_path / "deploy" / "flight.avi"))
    assert setup.calibration.width == 640 and setup.settings.rate_hz == 10.0
    render = service.load(_toml(tmp_path / "r.toml", 'world_seed = 3\n[camera]\n'
                                                     'source = "render"\n'))
    assert render.calibration is None and render.settings.world_seed == 3


# ---- the service as a process on loopback Zenoh --------------------------------------------

class Bus:
    """A Zenoh peer listening on a loopback endpoint that the service connects to, collecting
    the decoded camera messages (with their local arrival times)."""

    def __init__(self):
        import zenoh

        from activeteleop.services.runtime import zenoh_config

        self.endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
        self.session = zenoh.open(zenoh_config.peer_config(listen=[self.endpoint]))
        self.lock = threading.Lock()
        self.got: dict[str, list] = {"camera/image": [], "camera/calibration": [], "truth": []}
        self.drops = codec.DropCounters()
        self.subs = []
        for topic in self.got:
            key = keys.key(V, "uav-sim", topic)
            decode = codec.decoder_for_key(key, self.drops)

            def on_sample(sample, topic=topic, decode=decode, key=key):
                msg = decode(sample.payload, key=key, encoding=str(sample.encoding))
                if msg is not None:
                    with self.lock:
                        self.got[topic].append((time.monotonic(), msg))

            self.subs.append(self.session.declare_subscriber(key, on_sample))

    def env(self) -> dict[str, str]:
        from activeteleop.services.runtime import zenoh_config

        env = dict(os.environ, **{zenoh_config.ENV_CONNECT: self.endpoint,
                                  zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                                  zenoh_config.ENV_VEHICLE: V, "ACTIVETELEOP_LOG": "info"})
        env.pop(zenoh_config.ENV_CONFIG, None)
        return env

    def messages(self, topic: str) -> list:
        with self.lock:
            return [m for _, m in self.got[topic]]

    def wait_alive(self, proc: subprocess.Popen, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        key = keys.liveliness_key(V, "camera")
        while time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate(timeout=5)[1].decode()[-3000:]
            if list(self.session.liveliness().get(key, timeout=0.5)):
                return
            time.sleep(0.05)
        raise AssertionError("the camera service did not declare its liveliness token")

    def wait_for(self, topic: str, n: int, timeout_s: float) -> list:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(self.messages(topic)) < n:
            time.sleep(0.02)
        return self.messages(topic)

    def close(self):
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def _start(config: str, env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "activeteleop", "run", "camera", "--config",
                             config], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def _stop(proc: subprocess.Popen, timeout_s: float = 15.0) -> tuple[int, str]:
    """SIGINT, then the exit code and stderr; killed if it does not stop in time."""
    try:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=timeout_s)
    finally:
        _kill(proc)
    return proc.returncode, stderr.decode()


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


#: The synthetic video: N_FRAMES frames 160 x 120, MJPG in AVI (what VideoWriter writes here),
#: a background whose red channel ramps up (the frame index, also a check of BGR -> RGB) and
#: an ArUco marker (id 7, 48 px) moving 4 px to the east per frame.
N_FRAMES, W, H = 20, 160, 120
MARKER_ID = 7


def _video_frame(i: int) -> np.ndarray:
    frame = np.empty((H, W, 3), np.uint8)
    frame[:] = (40, 90, 20 + 8 * i)  # B, G, R
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_250)
    tile = np.full((64, 64), 255, np.uint8)
    tile[8:56, 8:56] = cv2.aruco.generateImageMarker(dictionary, MARKER_ID, 48)
    x = 8 + 4 * i
    frame[16:80, x:x + 64] = tile[:, :, None]
    return frame


def _marker_centre(i: int) -> tuple[float, float]:
    return 8 + 4 * i + 31.5, 16 + 31.5


def _write_video(path: Path) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (W, H))
    assert writer.isOpened()
    for i in range(N_FRAMES):
        writer.write(_video_frame(i))
    writer.release()


def _vision_node(calibration: pb.CameraCalibration) -> VisionNode:
    """The vision service's node for a received calibration, built as vision/service.py does."""
    c = calibration.calibration
    K, D = messages.intrinsics(calibration)
    hfov = np.degrees(2.0 * np.arctan(0.5 * c.width / K[0, 0]))
    node = VisionNode(CameraConfig(width=c.width, height=c.height, hfov_deg=hfov))
    node.detector = MarkerDetector(K, D if D.size else np.zeros(5))
    return node


def test_a_video_file_goes_on_the_bus_as_the_simulator_camera(tmp_path):
    _write_video(tmp_path / "flight.avi")
    # calibrated at 320 x 240; the file is 160 x 120: scaled
    _json(tmp_path / "cal.json", width=320, height=240,
          K=[200.0, 0, 159.5, 0, 200.0, 119.5, 0, 0, 1], D=[0.0] * 5)
    config = _toml(tmp_path / "cam.toml",
                   '[camera]\nsource = "flight.avi"\ncalibration = "cal.json"\n'
                   'scale_calibration = true\nloop = true\nrate_hz = 40\n'
                   'publish_calibration_hz = 5\n')
    bus = Bus()
    t0 = time.monotonic()
    proc = _start(config, bus.env())
    try:
        bus.wait_alive(proc, 30.0)
        images = bus.wait_for("camera/image", 2 * N_FRAMES + 5, 20.0)
        code, stderr = _stop(proc)
    finally:
        _kill(proc)
        bus.close()
    elapsed = time.monotonic() - t0
    assert code == 0, stderr[-3000:]
    assert len(images) >= 2 * N_FRAMES + 5, (len(images), stderr[-3000:])
    assert bus.drops.count() == 0
    calibrations = bus.messages("camera/calibration")
    assert calibrations
    for msg in calibrations:
        c = msg.calibration
        assert msg.header.source == "camera" and (c.width, c.height) == (W, H)
        assert list(c.K) == [100.0, 0.0, 79.5, 0.0, 100.0, 59.5, 0.0, 0.0, 1.0]
    node = _vision_node(calibrations[0])
    seqs = [m.header.seq for m in images]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    stamps = [m.header.stamp_ns for m in images]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    gaps = np.diff(stamps) * 1e-9
    assert 0.015 < float(np.median(gaps)) < 0.035  # 40 Hz
    assert abs(stamps[-1] - time.time_ns()) < 30e9
    for msg in images:
        assert msg.header.source == "camera"
        im = msg.image
        assert (im.width, im.height, im.encoding) == (W, H, "rgb8")
        pixels = messages.image_array(msg)
        frame = msg.header.seq % N_FRAMES  # the video, over and over
        r, g, b = pixels[90:].reshape(-1, 3).mean(axis=0)  # the background below the marker
        assert abs(r - (20 + 8 * frame)) < 4 and abs(g - 90) < 4 and abs(b - 40) < 4, \
            (msg.header.seq, r, g, b)
        det = node.on_image(msg.header.stamp_ns, pixels)  # what the vision service does
        assert det.ids.tolist() == [MARKER_ID]
        assert det.centres_px[0] == pytest.approx(_marker_centre(frame), abs=1.0)
        assert det.stamp_ns == msg.header.stamp_ns
    print(f"\nvideo file: {len(images)} images in {elapsed:.1f} s (process start to stop)")


def test_a_file_ends_the_service_and_bad_sources_exit_with_code_2(tmp_path):
    _write_video(tmp_path / "flight.avi")
    _json(tmp_path / "cal.json", width=W, height=H, K=[100.0, 0, 79.5, 0, 100.0, 59.5, 0, 0, 1])
    _json(tmp_path / "big.json", width=320, height=240,
          K=[200.0, 0, 159.5, 0, 200.0, 119.5, 0, 0, 1])
    env = dict(os.environ, ACTIVETELEOP_ZENOH_LISTEN="tcp/127.0.0.1:0",
               ACTIVETELEOP_VEHICLE=V, ACTIVETELEOP_LOG="info")
    for name in ("ACTIVETELEOP_ZENOH_CONNECT", "ACTIVETELEOP_ZENOH_CONFIG"):
        env.pop(name, None)
    runs = {
        "end": ('source = "flight.avi"\ncalibration = "cal.json"\nrate_hz = 200\n', 0,
                "end of video file"),
        "missing": ('source = "nothere.avi"\ncalibration = "cal.json"\n', 2,
                    f"cannot open video file {tmp_path / 'nothere.avi'}: no such file"),
        "not a video": ('source = "cal.json"\ncalibration = "cal.json"\n', 2,
                        "cannot open video file"),
        "device": ('source = "/dev/video57"\ncalibration = "cal.json"\n', 2,
                   "cannot open V4L2 device /dev/video57 (index 57)"),
        "size": ('source = "flight.avi"\ncalibration = "big.json"\n', 2,
                 "the images are 160x120 but the calibration is for 320x240"),
        "calibration": ('source = "flight.avi"\ncalibration = "bad.json"\n', 2,
                        "bad.json: K must have 9 values, got 6"),
    }
    _json(tmp_path / "bad.json", K=K9[:6])
    procs = {name: _start(_toml(tmp_path / f"{name.replace(' ', '_')}.toml",
                                f"[camera]\n{text}"), env)
             for name, (text, _, _) in runs.items()}
    try:
        for name, (_, code, expected) in runs.items():
            _, stderr = procs[name].communicate(timeout=30)
            assert procs[name].returncode == code, (name, stderr.decode()[-3000:])
            assert expected in stderr.decode(), (name, stderr.decode()[-3000:])
    finally:
        for proc in procs.values():
            _kill(proc)


def test_render_source_renders_the_world_at_the_vehicle_states(tmp_path):
    from activeteleop.services.uav_sim.render import MarkerWorld
    from activeteleop.services.uav_sim.service import UavSimSettings, camera_config, features

    config = _toml(tmp_path / "cam.toml", '[camera]\nsource = "render"\nrate_hz = 20\n')
    bus = Bus()
    state_key = keys.key(V, "uav-sim", "state")
    pub = bus.session.declare_publisher(state_key)
    stamper = codec.HeaderStamper("mavlink-bridge")
    positions = {"A": np.array([0.0, 0.0, 32.0]), "B": np.array([6.0, -4.0, 32.0])}
    sent: dict[int, str] = {}
    t0 = time.monotonic()
    proc = _start(config, bus.env())
    try:
        bus.wait_alive(proc, 30.0)
        time.sleep(0.3)
        assert not bus.messages("camera/image")  # no state yet: no image
        for phase in ("A", "B"):
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                stamp = time.time_ns()
                msg = messages.uav_state(stamper.header(stamp), positions[phase],
                                         [0.0, 0.0, 0.0], 32.0, hovering=True)
                pub.put(codec.encode(msg), encoding=codec.encoding(pb.UavState))
                sent[stamp] = phase
                time.sleep(0.02)
        time.sleep(1.0)  # no state any more: no image (the last is rendered at most once)
        n_after_states = len(bus.messages("camera/image"))
        time.sleep(0.5)
        images = bus.messages("camera/image")
        truths = bus.wait_for("truth", 2, 3.0)
        calibrations = bus.messages("camera/calibration")
        code, stderr = _stop(proc)
    finally:
        _kill(proc)
        pub.undeclare()
        bus.close()
    elapsed = time.monotonic() - t0
    assert code == 0, stderr[-3000:]
    assert "no UavState received yet" in stderr
    assert len(images) == n_after_states
    assert bus.drops.count() == 0
    sim = UavSimSettings()
    cam = camera_config(sim)
    true_features = features(sim)
    by_phase = {"A": [], "B": []}
    stamps = [m.header.stamp_ns for m in images]
    assert len(set(stamps)) == len(stamps)
    for msg in images:
        assert msg.header.source == "camera"
        assert msg.header.stamp_ns in sent, "an image not stamped with a UavState's stamp"
        assert (msg.image.width, msg.image.height, msg.image.encoding) == (320, 240, "rgb8")
        by_phase[sent[msg.header.stamp_ns]].append(msg)
    assert len(by_phase["A"]) >= 15 and len(by_phase["B"]) >= 15, \
        ({k: len(v) for k, v in by_phase.items()}, stderr[-2000:])
    with MarkerWorld(true_features) as world:
        expected = {k: world.render(p, cam) for k, p in positions.items()}
    assert not np.array_equal(expected["A"], expected["B"])
    for phase, msgs in by_phase.items():
        for msg in (msgs[0], msgs[-1]):
            np.testing.assert_array_equal(messages.image_array(msg), expected[phase])
    # the calibration is the simulator's pinhole, and vision finds the markers it should
    assert calibrations
    K, _ = cam.intrinsics()
    np.testing.assert_allclose(messages.intrinsics(calibrations[-1])[0], K)
    assert calibrations[-1].calibration.distortion_model == "plumb_bob"
    node = _vision_node(calibrations[-1])
    det = node.on_image(0, messages.image_array(by_phase["A"][0]))
    assert len(det) >= 5 and set(det.ids.tolist()) <= set(range(len(true_features)))
    assert truths
    ids, positions_w = messages.feature_truth_arrays(truths[0])
    assert ids.tolist() == list(range(len(true_features)))
    np.testing.assert_allclose(positions_w, true_features)
    print(f"\nrender: {len(images)} images ({len(by_phase['A'])} at A, {len(by_phase['B'])} "
          f"at B), {len(truths)} truths in {elapsed:.1f} s")


def test_pinhole_of_the_simulator_camera_matches_its_published_intrinsics():
    from activeteleop.services.uav_sim.service import UavSimSettings, camera_config

    cam = camera_config(UavSimSettings())
    cal = pinhole(cam)
    K, D = cam.intrinsics()
    np.testing.assert_array_equal(cal.K, K)
    assert cal.D.tolist() == D.tolist() and cal.hfov_deg == pytest.approx(90.0)
