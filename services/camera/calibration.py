"""Camera calibration files -> the intrinsics the bus carries (pure: no Zenoh, no capture).

Three formats, told apart by the file's suffix (and, for YAML, by its fields):

OpenCV FileStorage (``.yaml``, ``.yml``, ``.xml``): the output of OpenCV's calibration sample
(``samples/cpp/calibration.cpp``) and of its calibration tutorial::

    %YAML:1.0
    ---
    image_width: 640
    image_height: 480
    camera_matrix: !!opencv-matrix
       rows: 3
       cols: 3
       dt: d
       data: [ 530., 0., 319.5, 0., 530., 239.5, 0., 0., 1. ]
    distortion_coefficients: !!opencv-matrix
       rows: 5
       cols: 1
       dt: d
       data: [ -0.29, 0.1, 1e-3, -2e-4, 0. ]

  (XML: the same nodes under ``<opencv_storage>``; other fields such as ``nframes`` or
  ``avg_reprojection_error`` are ignored; field names are matched case-insensitively, so the
  tutorial's ``Camera_Matrix`` works too). The distortion model follows from the number of
  coefficients as in OpenCV: 4 (k1 k2 p1 p2, k3 = 0) or 5 -> ``plumb_bob``, 8 ->
  ``rational_polynomial``; 12 or 14 only if the thin-prism and tilt terms are zero (they are
  then dropped), because the bus carries plumb_bob or rational_polynomial only.

ROS ``camera_info`` YAML (``camera_calibration``'s output, ``.yaml``/``.yml``, recognised by its
``distortion_model`` field)::

    image_width: 640
    image_height: 480
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}

  (``rectification_matrix`` and ``projection_matrix`` are ignored: the camera is monocular).
  Both YAML flavours are read with cv2.FileStorage, which parses plain YAML too, so no YAML
  package is needed.

Simple JSON (``.json``)::

    {"width": 640, "height": 480, "K": [fx, 0, cx, 0, fy, cy, 0, 0, 1],
     "D": [k1, k2, p1, p2, k3], "distortion_model": "plumb_bob"}

  K may also be nested 3 x 3; ``distortion_model`` is optional (then inferred from len(D) as
  for OpenCV); ``D`` is required (``[]``: no distortion), so that a forgotten distortion is an
  error rather than a silently wrong bearing.

Every file is checked: a bad one raises ValueError naming the file and the field, e.g.
``calib.yaml: camera_matrix must have 9 values, got 6``. K must be an intrinsic matrix without
skew (the bus carries fx, fy, cx, cy), with its principal point inside the image. Fisheye
models (``equidistant``, ``kannala_brandt``) are refused: the vision front end undistorts with
OpenCV's pinhole model (cv2.undistortPoints), which would read fisheye coefficients wrongly.

`fit_to_image` matches a calibration to the size of the images actually delivered: equal
sizes pass; otherwise an error, unless scaling is allowed and the aspect ratio is the same
(the camera scales its image; a different aspect ratio means a crop, which scaling cannot
describe). Scaling by s maps pixel centres as u' = (u + 0.5) s - 0.5 (OpenCV's pixel centres
sit at integers), so fx' = s fx, cx' = (cx + 0.5) s - 0.5.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.codec import MAX_IMAGE_SIDE
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.uav_sim.camera import CameraConfig

#: Distortion models the bus and the vision front end take, and their number of coefficients.
BUS_MODELS = {"": 0, "plumb_bob": 5, "rational_polynomial": 8}
#: Fisheye model names (ROS, Foxglove, OpenCV's cv2.fisheye): refused, see the module doc.
FISHEYE_MODELS = ("equidistant", "kannala_brandt", "fisheye")
#: File suffixes of each format family.
FILESTORAGE_SUFFIXES = (".yaml", ".yml", ".xml")
JSON_SUFFIXES = (".json",)
#: Largest relative difference of the x and y scale factors that still counts as a scaling.
ASPECT_TOLERANCE = 0.01


@dataclass(frozen=True, eq=False)
class Calibration:
    """Pinhole intrinsics of a camera at one image size: K (3, 3) without skew, OpenCV
    distortion D (0, 5 or 8 coefficients) of `distortion_model`, and where they came from
    (`origin`: the file and its format, for messages and logs)."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = ""
    origin: str = ""

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view of the undistorted pinhole (degrees)."""
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    def message(self, header: pb.Header) -> pb.CameraCalibration:
        """The CameraCalibration bus message of these intrinsics."""
        return messages.camera_calibration(header, self.width, self.height, self.fx, self.fy,
                                           self.cx, self.cy, self.D, self.distortion_model)

    def scaled(self, width: int, height: int) -> Calibration:
        """These intrinsics for the same camera delivering width x height images (module doc:
        pixel centres map as (u + 0.5) s - 0.5); no check of the aspect ratio here."""
        sx, sy = width / self.width, height / self.height
        K = np.array([[self.fx * sx, 0.0, (self.cx + 0.5) * sx - 0.5],
                      [0.0, self.fy * sy, (self.cy + 0.5) * sy - 0.5],
                      [0.0, 0.0, 1.0]])
        return Calibration(int(width), int(height), K, self.D.copy(), self.distortion_model,
                           f"{self.origin} scaled to {width}x{height}")

    def __repr__(self) -> str:
        return (f"Calibration({self.width}x{self.height}, fx={self.fx:.3f}, fy={self.fy:.3f}, "
                f"cx={self.cx:.3f}, cy={self.cy:.3f}, {self.distortion_model or 'no'} "
                f"distortion {np.round(self.D, 6).tolist()}, from {self.origin or '?'})")


def pinhole(config: CameraConfig, origin: str = "ideal pinhole") -> Calibration:
    """The calibration of an ideal pinhole CameraConfig (the simulator's camera): its
    intrinsics() with zero plumb_bob distortion, as uav-sim publishes them."""
    K, D = config.intrinsics()
    return Calibration(config.width, config.height, K, np.asarray(D, dtype=float), "plumb_bob",
                       origin)


class CalibrationMismatchError(ValueError):
    """The images delivered do not fit the calibration (size, or aspect ratio when scaling)."""


def fit_to_image(cal: Calibration, width: int, height: int, scale: bool) -> Calibration:
    """cal for width x height images: cal itself if the sizes agree, cal.scaled(...) if `scale`
    and the aspect ratios agree, else CalibrationMismatchError saying what to do."""
    if (int(width), int(height)) == (cal.width, cal.height):
        return cal
    where = f"{cal.origin}: " if cal.origin else ""
    if not scale:
        raise CalibrationMismatchError(
            f"{where}the images are {width}x{height} but the calibration is for "
            f"{cal.width}x{cal.height}; calibrate the camera at {width}x{height}, have it "
            f"deliver {cal.width}x{cal.height} (a device: width, height), or set "
            f"scale_calibration = true if the camera only scales its image")
    sx, sy = width / cal.width, height / cal.height
    if abs(sx - sy) > ASPECT_TOLERANCE * max(sx, sy):
        raise CalibrationMismatchError(
            f"{where}cannot scale the {cal.width}x{cal.height} calibration to {width}x{height} "
            f"images: the aspect ratio differs (x {sx:.4f}, y {sy:.4f}), so the camera crops "
            f"rather than scales; calibrate the camera at {width}x{height}")
    return cal.scaled(width, height)


# ---- checks shared by every format ---------------------------------------------------------


def _fail(where: str, text: str) -> ValueError:
    return ValueError(f"{where}: {text}")


def _size(where: str, name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fail(where, f"{name} must be a whole number of pixels, got {value!r}")
    if value != int(value) or not 0 < value <= MAX_IMAGE_SIDE:
        raise _fail(where, f"{name} must be a whole number of pixels in 1..{MAX_IMAGE_SIDE}, "
                           f"got {value!r}")
    return int(value)


def _camera_matrix(where: str, name: str, values: list[float], width: int,
                   height: int) -> np.ndarray:
    if len(values) != 9:
        raise _fail(where, f"{name} must have 9 values, got {len(values)}")
    K = np.asarray(values, dtype=np.float64).reshape(3, 3)
    if not np.isfinite(K).all():
        raise _fail(where, f"{name} has non-finite values")
    if not (K[1, 0] == K[2, 0] == K[2, 1] == 0.0 and K[2, 2] == 1.0):
        raise _fail(where, f"{name} is not an intrinsic matrix (rows [fx 0 cx], [0 fy cy], "
                           f"[0 0 1]), got {K.ravel().tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise _fail(where, f"{name}: fx and fy must be positive, got {K[0, 0]}, {K[1, 1]}")
    if abs(K[0, 1]) > 1e-9 * K[0, 0]:
        raise _fail(where, f"{name} has a skew of {K[0, 1]} (its row 0, column 1): not "
                           f"supported, the bus carries fx, fy, cx, cy only")
    if not (0.0 <= K[0, 2] <= width and 0.0 <= K[1, 2] <= height):
        raise _fail(where, f"{name}: the principal point ({K[0, 2]}, {K[1, 2]}) lies outside "
                           f"the {width}x{height} image (width and height swapped?)")
    K[0, 1] = 0.0
    return K


def distortion(where: str, name: str, values: list[float],
               model: str | None) -> tuple[np.ndarray, str]:
    """(D, model) for the bus from a file's coefficients and its model name (None: infer it
    from the number of coefficients, as OpenCV does); ValueError naming the field if the bus
    cannot carry them (module doc)."""
    D = np.asarray(values, dtype=np.float64).ravel()
    n = D.size
    if not np.isfinite(D).all():
        raise _fail(where, f"{name} has non-finite values")
    if model is None:
        if n in (0, 5):
            return D, "" if n == 0 else "plumb_bob"
        if n == 4:
            return np.append(D, 0.0), "plumb_bob"
        if n == 8:
            return D, "rational_polynomial"
        if n in (12, 14):
            if np.any(D[8:] != 0.0):
                raise _fail(where, f"{name}: {n} coefficients with non-zero thin-prism or tilt "
                                   f"terms (after the 8th): not supported, the bus carries "
                                   f"plumb_bob (5) or rational_polynomial (8)")
            return D[:8], "rational_polynomial"
        raise _fail(where, f"{name} must have 0, 4, 5, 8, 12 or 14 values, got {n}")
    model = model.strip()
    if model.lower() in FISHEYE_MODELS:
        raise _fail(where, f"distortion_model {model!r} (fisheye) is not supported: the vision "
                           f"front end undistorts with the pinhole model (plumb_bob, "
                           f"rational_polynomial)")
    if model.lower() == "none":
        model = ""
    if model not in BUS_MODELS:
        raise _fail(where, f"distortion_model must be one of "
                           f"{', '.join(repr(m) for m in BUS_MODELS)}, got {model!r}")
    expected = BUS_MODELS[model]
    if model == "" and n and not np.any(D):
        return np.zeros(0), ""
    if n != expected:
        raise _fail(where, f"{name} must have {expected} values for distortion_model "
                           f"{model!r}, got {n}")
    return D, model


def from_values(where: str, width: Any, height: Any, K: list[float], D: list[float],
                model: str | None, names: tuple[str, str, str, str] = ("width", "height", "K",
                                                                        "D"),
                origin: str = "") -> Calibration:
    """A checked Calibration of raw values read from a file (`where` names it in errors,
    `names` are the file's own field names for width, height, K and D)."""
    w = _size(where, names[0], width)
    h = _size(where, names[1], height)
    Kmat = _camera_matrix(where, names[2], K, w, h)
    Dvec, model = distortion(where, names[3], D, model)
    return Calibration(w, h, Kmat, Dvec, model, origin or where)


# ---- OpenCV FileStorage (OpenCV YAML/XML and ROS camera_info YAML) -------------------------


def _is_number(node: cv2.FileNode) -> bool:
    return node.type() in (cv2.FileNode_INT, cv2.FileNode_REAL)


def _fs_number(where: str, name: str, node: cv2.FileNode | None) -> float:
    if node is None or node.empty() or node.type() == cv2.FileNode_NONE:
        raise _fail(where, f"{name} is missing")
    if not _is_number(node):
        got = f", got {node.string()!r}" if node.isString() else ""
        raise _fail(where, f"{name} must be a number{got}")
    return float(node.real())


def _fs_values(where: str, name: str, node: cv2.FileNode | None, ros: bool
               ) -> tuple[list[float], str]:
    """(values, field name for messages) of a matrix node: an opencv-matrix or ROS
    {rows, cols, data} map, or a plain sequence."""
    if node is None or node.empty() or node.type() == cv2.FileNode_NONE:
        raise _fail(where, f"{name} is missing")
    label = name
    shape: tuple[int, int] | None = None
    if node.isMap():
        data = node.getNode("data")
        if ros:
            label = f"{name}.data"
        if data.empty() or not data.isSeq():
            raise _fail(where, f"{label} is missing (expected a matrix with rows, cols, data)")
        rows, cols = node.getNode("rows"), node.getNode("cols")
        if _is_number(rows) and _is_number(cols):
            shape = (int(rows.real()), int(cols.real()))
        node = data
    elif not node.isSeq():
        raise _fail(where, f"{name} must be a matrix (rows, cols, data) or a list of numbers")
    values = []
    for i in range(node.size()):
        item = node.at(i)
        if not _is_number(item):
            raise _fail(where, f"{label}[{i}] must be a number")
        values.append(float(item.real()))
    if shape is not None and shape[0] * shape[1] != len(values):
        if name.lower() == "camera_matrix" and len(values) != 9:
            raise _fail(where, f"{label} must have 9 values, got {len(values)}")
        raise _fail(where, f"{label} has {len(values)} values but rows x cols = "
                           f"{shape[0]} x {shape[1]}")
    return values, label


def _open_filestorage(path: Path) -> cv2.FileStorage:
    if not path.is_file():
        raise ValueError(f"{path}: no such calibration file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        opened = fs.isOpened()
    except Exception as exc:  # cv2.error, or SystemError wrapping it for a parse error
        cause = exc.__cause__ or exc
        text = " ".join(str(cause).split())
        raise ValueError(f"{path}: not a readable OpenCV FileStorage/ROS YAML or XML file "
                         f"({text[-160:]})") from None
    if not opened:
        raise ValueError(f"{path}: cannot read the file as OpenCV FileStorage (YAML/XML)")
    return fs


def load_filestorage(path: str | Path) -> Calibration:
    """A calibration from an OpenCV FileStorage YAML/XML file or a ROS camera_info YAML."""
    path = Path(path)
    where = str(path)
    fs = _open_filestorage(path)
    try:
        root = fs.root()
        if not root.isMap():
            raise _fail(where, "expected a map of fields (image_width, camera_matrix, ...)")
        names = root.keys()  # a cv2.FileNode is not iterable
        by_name = {k.lower(): k for k in names}

        def node(name: str) -> cv2.FileNode | None:
            key = by_name.get(name)
            return None if key is None else fs.getNode(key)

        model_node = node("distortion_model")
        ros = model_node is not None and not model_node.empty()
        model: str | None = None
        if ros:
            if not model_node.isString():
                raise _fail(where, "distortion_model must be a string")
            model = model_node.string()
        width = _fs_number(where, "image_width", node("image_width"))
        height = _fs_number(where, "image_height", node("image_height"))
        K, k_name = _fs_values(where, "camera_matrix", node("camera_matrix"), ros)
        D, d_name = _fs_values(where, "distortion_coefficients",
                               node("distortion_coefficients"), ros)
    finally:
        fs.release()
    fmt = "ROS camera_info" if ros else "OpenCV"
    return from_values(where, width, height, K, D, model,
                       names=("image_width", "image_height", k_name, d_name),
                       origin=f"{path} ({fmt})")


# ---- simple JSON ---------------------------------------------------------------------------


def _json_numbers(where: str, name: str, value: Any) -> list[float]:
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        value = [v for row in value for v in row]  # nested rows
    if not isinstance(value, list):
        raise _fail(where, f"{name} must be a list of numbers, got {type(value).__name__}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _fail(where, f"{name}[{i}] must be a number, got {v!r}")
        out.append(float(v))
    return out


def load_json(path: str | Path) -> Calibration:
    """A calibration from the simple JSON format (module doc)."""
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such calibration file")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise _fail(where, "expected a JSON object {width, height, K, D, distortion_model}")
    for name in ("width", "height", "K", "D"):
        if name not in data:
            raise _fail(where, f"{name} is missing")
    model = data.get("distortion_model")
    if model is not None and not isinstance(model, str):
        raise _fail(where, f"distortion_model must be a string, got {model!r}")
    unknown = sorted(set(data) - {"width", "height", "K", "D", "distortion_model"})
    if unknown:
        raise _fail(where, f"unknown field(s) {', '.join(unknown)}")
    return from_values(where, data["width"], data["height"], _json_numbers(where, "K", data["K"]),
                       _json_numbers(where, "D", data["D"]), model,
                       origin=f"{path} (JSON)")


def load_calibration(path: str | Path) -> Calibration:
    """The calibration in the file at path, by its suffix: .yaml/.yml/.xml (OpenCV
    FileStorage or ROS camera_info) or .json; ValueError naming the file and the field."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in FILESTORAGE_SUFFIXES:
        return load_filestorage(path)
    if suffix in JSON_SUFFIXES:
        return load_json(path)
    raise ValueError(f"{path}: unknown calibration format {suffix or '(no suffix)'!r}: use "
                     f"{', '.join(FILESTORAGE_SUFFIXES + JSON_SUFFIXES)}")
