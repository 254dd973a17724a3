"""Encoding, decoding and validation of the bus messages (schemas: proto/activeteleop/v1).

Publishing::

    stamper = HeaderStamper("estimator")                  # one per published key
    msg = messages.assistive_force(stamper.header(stamp_ns), f_a, j_bar, n_in_view)
    publisher.put(encode(msg), encoding=encoding(pb.AssistiveForce))

Receiving::

    force_in = Decoder(pb.AssistiveForce)                # or decoder_for_key(key, counters)
    msg = force_in(sample.payload.to_bytes(), key=str(sample.key_expr))
    if msg is not None:                                   # None: counted, logged, dropped
        node.receive_force(messages.vector(msg.f_a_n), messages.seconds(msg.header.stamp_ns))

A payload is dropped (counted per key, logged at most once per key per ``log_interval_s``)
when it does not parse, is too large, names another schema in its Zenoh encoding, or parses but
fails `validate`. Protobuf parses most random byte strings into *some* message, so validation
is what turns garbage into a drop: a header with a source, every required sub-message present,
every float finite, the documented array lengths, enums among the named values, and no unknown
fields in our messages. The schema numbers the fields of each message type in a range of its
own, so a payload of another type arrives as unknown fields only and is dropped as well: nothing
but a well-formed VelocityCommand ever becomes a command. Decoding never raises.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

import numpy as np
from google.protobuf.message import DecodeError, Message
from google.protobuf.unknown_fields import UnknownFieldSet

from activeteleop.protocol import keys, messages
from activeteleop.protocol.descriptors import descriptor_set
from activeteleop.protocol.generated import messages_pb2 as pb

M = TypeVar("M", bound=Message)

#: Largest feature id (marker id) on the bus; ids index lookup tables in the estimator.
MAX_FEATURE_ID = 65535
#: Tolerance on the norm of a unit bearing.
UNIT_NORM_TOL = 1e-6
#: Relative tolerance on the symmetry of a covariance.
SYMMETRY_TOL = 1e-9
#: Longest header.source accepted.
MAX_SOURCE_LEN = 128
#: Longest header.instance accepted.
MAX_INSTANCE_LEN = 64
#: Largest image side (pixels) accepted.
MAX_IMAGE_SIDE = 16384
#: A preview JPEG larger than this (bytes) is refused.
MAX_JPEG_BYTES = 2 * 1024 * 1024
#: Payloads larger than this (bytes) are dropped unparsed (a 4K RGBA image is 33 MB).
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
#: Zenoh encoding of our payloads: this prefix and the message's full name.
ENCODING_PREFIX = "application/protobuf;"
#: Most vehicles a FleetMap holds (one bit of a uint32 contributors mask each).
MAX_FLEET_VEHICLES = messages.MAX_FLEET_VEHICLES
#: Topic of every service's ServiceStatus (not yet in keys.TOPICS).
STATUS_TOPIC = "status"

#: The message type published on each (service, topic) of keys.TOPICS.
TOPIC_TYPES: dict[tuple[str, str], type[Message]] = {
    ("master", "command"): pb.VelocityCommand,
    ("master", "state"): pb.MasterState,
    ("uav-sim", "state"): pb.UavState,
    ("uav-sim", "gps"): pb.GpsFix,
    ("uav-sim", "velocity"): pb.VelocityMeasurement,
    ("uav-sim", "camera/image"): pb.CameraImage,
    ("preview", "image"): pb.CameraJpeg,
    ("uav-sim", "camera/calibration"): pb.CameraCalibration,
    ("vision", "bearings"): pb.Bearings,
    ("estimator", "force"): pb.AssistiveForce,
    ("estimator", "map"): pb.FeatureMap,
    ("map", "world"): pb.FleetMap,
    ("group", "force"): pb.AssistiveForce,
    ("group", "state"): pb.UavState,
    ("uav-sim", "truth"): pb.FeatureTruth,
    ("operator", "vehicle-command"): pb.VehicleCommand,
    ("mavlink-bridge", "vehicle"): pb.VehicleStatus,
    ("operator", "input"): pb.OperatorInput,
    ("device", "state"): pb.DeviceState,
    ("master", "device-force"): pb.DeviceForce,
}

#: Every top-level message type of the schema (each carries a Header as field 1).
MESSAGE_TYPES: tuple[type[Message], ...] = (
    pb.VelocityCommand,
    pb.MasterState,
    pb.AssistiveForce,
    pb.UavState,
    pb.GpsFix,
    pb.VelocityMeasurement,
    pb.Bearings,
    pb.CameraCalibration,
    pb.CameraImage,
    pb.CameraJpeg,
    pb.FeatureMap,
    pb.FleetMap,
    pb.FeatureTruth,
    pb.VehicleCommand,
    pb.VehicleStatus,
    pb.ServiceStatus,
    pb.OperatorInput,
    pb.DeviceState,
    pb.DeviceForce,
)

_PACKAGE = pb.DESCRIPTOR.package + "."
_log = logging.getLogger(__name__)


class InvalidMessageError(ValueError):
    """Raised by `encode` for a message that fails validation."""


def message_type_for_key(key_expr: str) -> type[Message]:
    """The message type carried by a concrete key; ValueError for a key with no type."""
    _, service, topic = keys.parse(key_expr)
    if topic == STATUS_TOPIC:
        return pb.ServiceStatus
    try:
        return TOPIC_TYPES[(service, topic)]
    except KeyError:
        raise ValueError(f"no message type for {key_expr!r}") from None


def encoding(message_type: type[Message] | Message) -> str:
    """The Zenoh encoding string of a message type, e.g.
    'application/protobuf;activeteleop.v1.VelocityCommand'."""
    return ENCODING_PREFIX + message_type.DESCRIPTOR.full_name


def file_descriptor_set(message_type: type[Message] | Message) -> bytes:
    """The schema blob of an MCAP protobuf channel: the message's schema file and its
    dependencies as a FileDescriptorSet."""
    return descriptor_set([message_type.DESCRIPTOR.file])


# ---- validation ----------------------------------------------------------------------------

def _floats(container) -> np.ndarray:
    return np.asarray(container, dtype=np.float64)


def _all_finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def _header(msg: Message) -> str | None:
    if not msg.HasField("header"):
        return "missing header"
    h = msg.header
    if h.stamp_ns < 0:
        return "negative header.stamp_ns"
    if not h.source:
        return "empty header.source"
    if len(h.source) > MAX_SOURCE_LEN:
        return "header.source too long"
    if len(h.instance) > MAX_INSTANCE_LEN:
        return "header.instance too long"
    return None


def _vector(msg: Message, name: str) -> str | None:
    if not msg.HasField(name):
        return f"missing {name}"
    v = getattr(msg, name)
    values = (v.x, v.y) if isinstance(v, pb.Vector2) else (v.x, v.y, v.z)
    return None if _all_finite(values) else f"non-finite {name}"


def _array(msg: Message, name: str, length: int) -> str | None:
    values = getattr(msg, name)
    if len(values) != length:
        return f"{name} has {len(values)} values, expected {length}"
    return None if np.isfinite(_floats(values)).all() else f"non-finite {name}"


def _covariances(values: np.ndarray, name: str) -> str | None:
    """values: (k, 9) flattened row-major 3x3 matrices."""
    if not np.isfinite(values).all():
        return f"non-finite {name}"
    c = values.reshape(-1, 3, 3)
    if (np.diagonal(c, axis1=1, axis2=2) < 0).any():
        return f"negative variance in {name}"
    scale = np.maximum(1.0, np.abs(c).max(axis=(1, 2), initial=0.0))
    with np.errstate(over="ignore"):  # huge (finite) garbage: inf, then asymmetric
        asymmetry = np.abs(c - c.transpose(0, 2, 1)).max(axis=(1, 2), initial=0.0)
    if not (asymmetry <= SYMMETRY_TOL * scale).all():
        return f"asymmetric {name}"
    return None


def _covariance(msg: Message, name: str) -> str | None:
    values = getattr(msg, name)
    if len(values) != 9:
        return f"{name} has {len(values)} values, expected 9"
    return _covariances(_floats(values), name)


def _feature_ids(ids) -> tuple[np.ndarray, str | None]:
    arr = np.asarray(ids, dtype=np.int64)
    if arr.size:
        ordered = np.sort(arr)
        if ordered[-1] > MAX_FEATURE_ID:
            return arr, f"feature id above {MAX_FEATURE_ID}"
        if (ordered[1:] == ordered[:-1]).any():
            return arr, "duplicate feature ids"
    return arr, None


def _timestamp(ts, stamp_ns: int, name: str) -> str | None:
    if not 0 <= ts.nanos < 1_000_000_000:
        return f"{name}.nanos out of range"
    if ts.seconds * 1_000_000_000 + ts.nanos != stamp_ns:
        return f"{name} differs from header.stamp_ns"
    return None


def _velocity_command(m: pb.VelocityCommand) -> str | None:
    return _vector(m, "v_s_mps")


def _master_state(m: pb.MasterState) -> str | None:
    for name in ("x_m", "x_m_dot", "r_m", "f_m"):
        reason = _array(m, name, 6)
        if reason:
            return reason
    if not _all_finite((m.tank_level, m.coupling_energy, m.tank_available)):
        return "non-finite tank figures"
    return None


def _assistive_force(m: pb.AssistiveForce) -> str | None:
    return _vector(m, "f_a_n") or _vector(m, "j_bar_mps")


def _uav_state(m: pb.UavState) -> str | None:
    reason = _vector(m, "position_m") or _vector(m, "velocity_mps")
    if reason:
        return reason
    if not math.isfinite(m.altitude_m):
        return "non-finite altitude_m"
    if m.mode not in (pb.FLIGHT_MODE_HOVER, pb.FLIGHT_MODE_VELOCITY):
        return f"bad mode {m.mode}"
    return None


def _gps_fix(m: pb.GpsFix) -> str | None:
    return _vector(m, "position_m") or _covariance(m, "position_covariance_m2")


def _velocity_measurement(m: pb.VelocityMeasurement) -> str | None:
    return _vector(m, "velocity_mps") or _covariance(m, "velocity_covariance_m2ps2")


def _bearings(m: pb.Bearings) -> str | None:
    ids, reason = _feature_ids(m.feature_ids)
    if reason:
        return reason
    if len(m.bearings) != 3 * ids.size:
        return f"{len(m.bearings)} bearing values for {ids.size} ids, expected 3 per id"
    s = _floats(m.bearings).reshape(-1, 3)
    if not np.isfinite(s).all():
        return "non-finite bearings"
    # | |s|^2 - 1 | <= 2 tol  <=>  | |s| - 1 | <= tol, to first order (einsum overflows huge
    # garbage to inf without a warning, and inf is rejected)
    off = np.abs(np.einsum("ij,ij->i", s, s) - 1.0)
    if not (off <= 2 * UNIT_NORM_TOL).all():
        return "bearing not a unit vector"
    return None


#: Distortion models accepted in CameraCalibration and their number of coefficients.
DISTORTION_MODELS = {"": 0, "plumb_bob": 5, "rational_polynomial": 8, "kannala_brandt": 4}


def _camera_calibration(m: pb.CameraCalibration) -> str | None:
    if not m.HasField("calibration"):
        return "missing calibration"
    c = m.calibration
    if not (0 < c.width <= MAX_IMAGE_SIDE and 0 < c.height <= MAX_IMAGE_SIDE):
        return "bad calibration width/height"
    if len(c.K) != 9 or not _all_finite(c.K):
        return "calibration.K must hold 9 finite values"
    K = c.K
    if not (K[0] > 0 and K[4] > 0 and K[3] == K[6] == K[7] == 0 and K[8] == 1):
        return "calibration.K is not an intrinsic matrix"
    if c.distortion_model not in DISTORTION_MODELS:
        return f"unknown distortion model {c.distortion_model!r}"
    if len(c.D) != DISTORTION_MODELS[c.distortion_model] or not _all_finite(c.D):
        return "calibration.D does not match the distortion model"
    for name, length in (("R", 9), ("P", 12)):
        values = getattr(c, name)
        if len(values) not in (0, length) or not _all_finite(values):
            return f"calibration.{name} must be empty or {length} finite values"
    if c.HasField("timestamp"):
        return _timestamp(c.timestamp, m.header.stamp_ns, "calibration.timestamp")
    return None


#: Bytes per pixel of the RawImage encodings accepted (nv12 is handled apart).
BYTES_PER_PIXEL = {
    "mono8": 1, "8UC1": 1, "mono16": 2, "16UC1": 2, "rgb8": 3, "bgr8": 3, "8UC3": 3,
    "rgba8": 4, "bgra8": 4, "32FC1": 4, "bayer_rggb8": 1, "bayer_bggr8": 1, "bayer_gbrg8": 1,
    "bayer_grbg8": 1, "uyvy": 2, "yuyv": 2, "yuv422": 2, "yuv422_yuy2": 2, "nv12": 1,
}


def _camera_image(m: pb.CameraImage) -> str | None:
    if not m.HasField("image"):
        return "missing image"
    im = m.image
    if not (0 < im.width <= MAX_IMAGE_SIDE and 0 < im.height <= MAX_IMAGE_SIDE):
        return "bad image width/height"
    bpp = BYTES_PER_PIXEL.get(im.encoding)
    if bpp is None:
        return f"unknown image encoding {im.encoding!r}"
    if im.step < im.width * bpp:
        return "image.step shorter than a row"
    rows = im.height
    if im.encoding == "nv12":
        if im.width % 2 or im.height % 2:
            return "nv12 image with odd width/height"
        rows = im.height * 3 // 2
    if len(im.data) != im.step * rows:
        return f"image.data has {len(im.data)} bytes, expected {im.step * rows}"
    if im.HasField("timestamp"):
        return _timestamp(im.timestamp, m.header.stamp_ns, "image.timestamp")
    return None


def _camera_jpeg(m: pb.CameraJpeg) -> str | None:
    if not m.HasField("image"):
        return "missing image"
    im = m.image
    if im.format != "jpeg":
        return f"image.format must be 'jpeg', got {im.format!r}"
    if not 4 <= len(im.data) <= MAX_JPEG_BYTES or im.data[:2] != b"\xff\xd8":
        return "image.data is not a JPEG (FF D8 ..., at most 2 MB)"
    if im.frame_id != "camera":
        return f"image.frame_id must be 'camera', got {im.frame_id!r}"
    if im.HasField("timestamp"):
        return _timestamp(im.timestamp, m.header.stamp_ns, "image.timestamp")
    return None


def _feature_map(m: pb.FeatureMap) -> str | None:
    ids, reason = _feature_ids(m.feature_ids)
    if reason:
        return reason
    n = ids.size
    for name, per in (("positions_m", 3), ("covariances_m2", 9), ("status", 1),
                      ("inverse_depth_per_m", 1), ("inverse_depth_var_per_m2", 1)):
        if len(getattr(m, name)) != per * n:
            return f"{name} has {len(getattr(m, name))} values, expected {per} per id ({n} ids)"
    for name in ("positions_m", "inverse_depth_per_m", "inverse_depth_var_per_m2"):
        if not np.isfinite(_floats(getattr(m, name))).all():
            return f"non-finite {name}"
    if (_floats(m.inverse_depth_var_per_m2) < 0).any():
        return "negative inverse_depth_var_per_m2"
    status = np.asarray(m.status, dtype=np.int64)
    if not np.isin(status, (pb.FEATURE_STATUS_TRACKED, pb.FEATURE_STATUS_LOST)).all():
        return "bad feature status"
    return _covariances(_floats(m.covariances_m2).reshape(n, 9), "covariances_m2")


_MAP_FUSIONS = frozenset(v.number for v in pb.MapFusion.DESCRIPTOR.values) - {0}


def _fleet_map(m: pb.FleetMap) -> str | None:
    ids, reason = _feature_ids(m.feature_ids)
    if reason:
        return reason
    n, k = ids.size, len(m.vehicles)
    if (ids[1:] < ids[:-1]).any():
        return "feature ids not sorted"
    for name, per in (("positions_m", 3), ("covariances_m2", 9), ("contributors", 1)):
        if len(getattr(m, name)) != per * n:
            return f"{name} has {len(getattr(m, name))} values, expected {per} per id ({n} ids)"
    if k > MAX_FLEET_VEHICLES:
        return f"{k} vehicles, at most {MAX_FLEET_VEHICLES}"
    for vehicle in m.vehicles:
        if len(vehicle) > MAX_SOURCE_LEN or not keys.is_name(vehicle):
            return f"bad vehicle id {vehicle[:40]!r}"
    if any(a >= b for a, b in zip(m.vehicles, m.vehicles[1:], strict=False)):
        return "vehicles not sorted and unique"
    for name in ("vehicle_map_stamps_ns", "vehicle_stale"):
        if len(getattr(m, name)) != k:
            return f"{name} has {len(getattr(m, name))} values, expected 1 per vehicle ({k})"
    if any(stamp < 0 for stamp in m.vehicle_map_stamps_ns):
        return "negative vehicle_map_stamps_ns"
    if m.fusion not in _MAP_FUSIONS:
        return "unspecified or unknown fusion"
    masks = np.asarray(m.contributors, dtype=np.int64)
    if ((masks == 0) | (masks >= 1 << k)).any():
        return f"a contributors mask is 0 or names no vehicle of the {k}"
    if not np.isfinite(_floats(m.positions_m)).all():
        return "non-finite positions_m"
    return _covariances(_floats(m.covariances_m2).reshape(n, 9), "covariances_m2")


def _feature_truth(m: pb.FeatureTruth) -> str | None:
    ids, reason = _feature_ids(m.feature_ids)
    if reason:
        return reason
    if len(m.positions_m) != 3 * ids.size:
        return f"positions_m has {len(m.positions_m)} values, expected 3 per id ({ids.size} ids)"
    if not np.isfinite(_floats(m.positions_m)).all():
        return "non-finite positions_m"
    return None


def _vehicle_command(m: pb.VehicleCommand) -> str | None:
    if m.action not in _VEHICLE_ACTIONS:
        return "unspecified or unknown action"
    if not (math.isfinite(m.takeoff_altitude_m) and m.takeoff_altitude_m >= 0):
        return "takeoff_altitude_m must be finite and >= 0"
    return None


_VEHICLE_ACTIONS = frozenset(v.number for v in pb.VehicleAction.DESCRIPTOR.values) - {0}


def _vehicle_status(m: pb.VehicleStatus) -> str | None:
    if not _all_finite((m.heartbeat_age_s, m.streaming_s, m.roll_rad, m.pitch_rad, m.yaw_rad)):
        return "non-finite number"
    if m.heartbeat_age_s < -1 or m.streaming_s < 0:
        return "negative heartbeat_age_s or streaming_s"
    if m.autopilot not in ("", "px4", "ardupilot"):
        return f"unknown autopilot {m.autopilot[:20]!r}"
    return None


def _operator_input(m: pb.OperatorInput) -> str | None:
    reason = _vector(m, "deflection")
    if reason:
        return reason
    if math.hypot(m.deflection.x, m.deflection.y) > 1.0 + UNIT_NORM_TOL:
        return "deflection outside the unit disc"
    if len(m.pilot) > MAX_SOURCE_LEN or len(m.device) > MAX_SOURCE_LEN:
        return "pilot or device name too long"
    return None


def _device_state(m: pb.DeviceState) -> str | None:
    for name in ("x_m", "x_m_dot", "f_m_rendered"):
        reason = _array(m, name, 6)
        if reason:
            return reason
    return None


def _device_force(m: pb.DeviceForce) -> str | None:
    reason = _array(m, "f_m", 6)
    if reason:
        return reason
    if not (math.isfinite(m.hold_s) and m.hold_s > 0):
        return "hold_s must be finite and > 0"
    return None


def _service_status(m: pb.ServiceStatus) -> str | None:
    return None if all(m.drops_by_key) else "empty key in drops_by_key"


_VALIDATORS: dict[str, Callable[[Message], str | None]] = {
    pb.VelocityCommand.DESCRIPTOR.full_name: _velocity_command,
    pb.MasterState.DESCRIPTOR.full_name: _master_state,
    pb.AssistiveForce.DESCRIPTOR.full_name: _assistive_force,
    pb.UavState.DESCRIPTOR.full_name: _uav_state,
    pb.GpsFix.DESCRIPTOR.full_name: _gps_fix,
    pb.VelocityMeasurement.DESCRIPTOR.full_name: _velocity_measurement,
    pb.Bearings.DESCRIPTOR.full_name: _bearings,
    pb.CameraCalibration.DESCRIPTOR.full_name: _camera_calibration,
    pb.CameraImage.DESCRIPTOR.full_name: _camera_image,
    pb.CameraJpeg.DESCRIPTOR.full_name: _camera_jpeg,
    pb.FeatureMap.DESCRIPTOR.full_name: _feature_map,
    pb.FleetMap.DESCRIPTOR.full_name: _fleet_map,
    pb.FeatureTruth.DESCRIPTOR.full_name: _feature_truth,
    pb.VehicleCommand.DESCRIPTOR.full_name: _vehicle_command,
    pb.VehicleStatus.DESCRIPTOR.full_name: _vehicle_status,
    pb.ServiceStatus.DESCRIPTOR.full_name: _service_status,
    pb.OperatorInput.DESCRIPTOR.full_name: _operator_input,
    pb.DeviceState.DESCRIPTOR.full_name: _device_state,
    pb.DeviceForce.DESCRIPTOR.full_name: _device_force,
}


_SubFields = tuple[tuple[str, ...], tuple[str, ...]]
_SUB_FIELDS: dict[str, _SubFields] = {}


def _sub_fields(descriptor) -> _SubFields:
    """(singular, repeated) fields of a message type holding our (activeteleop.v1) messages,
    map fields excluded; cached per type."""
    plan = _SUB_FIELDS.get(descriptor.full_name)
    if plan is None:
        singular, repeated = [], []
        for field in descriptor.fields:
            sub = field.message_type
            if sub is None or sub.GetOptions().map_entry or not sub.full_name.startswith(_PACKAGE):
                continue
            (repeated if field.is_repeated else singular).append(field.name)
        plan = _SUB_FIELDS[descriptor.full_name] = (tuple(singular), tuple(repeated))
    return plan


def unknown_fields(msg: Message) -> str | None:
    """Name of the first of our (activeteleop.v1) messages inside msg that holds unknown
    fields, or None. Embedded Foxglove messages are not inspected (they may evolve upstream)."""
    descriptor = msg.DESCRIPTOR
    if len(UnknownFieldSet(msg)):
        return descriptor.full_name
    singular, repeated = _sub_fields(descriptor)
    for name in singular:
        if msg.HasField(name):
            found = unknown_fields(getattr(msg, name))
            if found:
                return found
    for name in repeated:
        for item in getattr(msg, name):
            found = unknown_fields(item)
            if found:
                return found
    return None


def validate(msg: Message) -> str | None:
    """Why msg is not a valid bus message, or None if it is. Never raises."""
    return _reason(msg, unknown_too=True)


def _reason(msg: Message, unknown_too: bool) -> str | None:
    try:
        check = _VALIDATORS.get(msg.DESCRIPTOR.full_name)
        if check is None:
            return f"not a bus message type: {msg.DESCRIPTOR.full_name}"
        reason = _header(msg) or check(msg)
        if reason is None and unknown_too:
            found = unknown_fields(msg)
            if found:
                reason = f"unknown fields in {found}"
        return reason
    except Exception as exc:  # a validator must never take a service down
        return f"validation error: {type(exc).__name__}: {exc}"


def encode(msg: Message, *, check: bool = True) -> bytes:
    """Serialize msg; with check (default), raise InvalidMessageError if it fails `validate`, so
    that NaN, inf or a malformed message never leaves a node. The walk for unknown fields is left
    out here: a message holds unknown fields only when it was parsed from bytes that had them,
    every Decoder that publishers take messages from refuses those (only a tolerant reader,
    ``allow_unknown_fields``, keeps them, and readers do not publish), and the walk is half the
    cost of validating a small message."""
    if check:
        reason = _reason(msg, unknown_too=False)
        if reason is not None:
            raise InvalidMessageError(f"{msg.DESCRIPTOR.full_name}: {reason}")
    return msg.SerializeToString(deterministic=True)


# ---- headers -------------------------------------------------------------------------------

class HeaderStamper:
    """Headers of one publisher (one key): its source name, its process's instance and a
    sequence number counting up from first_seq, one per header made. Thread-safe."""

    def __init__(self, source: str, first_seq: int = 0, instance: str = "") -> None:
        if not source or len(source) > MAX_SOURCE_LEN:
            raise ValueError(f"a header source must have 1 to {MAX_SOURCE_LEN} characters")
        if len(instance) > MAX_INSTANCE_LEN:
            raise ValueError(f"a header instance has at most {MAX_INSTANCE_LEN} characters")
        if first_seq < 0:
            raise ValueError("first_seq must be >= 0")
        self.source = source
        self.instance = instance
        self._next = first_seq
        self._lock = threading.Lock()

    @property
    def next_seq(self) -> int:
        return self._next

    def header(self, stamp_ns: int) -> pb.Header:
        """A new Header stamped stamp_ns (ns, the bus clock) with the next sequence number."""
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            raise ValueError(f"stamp_ns must be >= 0, got {stamp_ns}")
        with self._lock:
            seq = self._next
            self._next += 1
        return pb.Header(stamp_ns=stamp_ns, seq=seq, source=self.source,
                         instance=self.instance)

    def stamp(self, msg: M, stamp_ns: int) -> M:
        """Fill msg.header in place (next sequence number) and return msg."""
        msg.header.CopyFrom(self.header(stamp_ns))
        return msg


# ---- decoding ------------------------------------------------------------------------------

#: Counters keep at most this many distinct keys; the rest are counted under OTHER_KEYS.
MAX_TRACKED_KEYS = 1024
OTHER_KEYS = "<other keys>"
MAX_KEY_LEN = 256


class DropCounters:
    """Per-key counts of dropped payloads, with a log line at most once per key per
    interval_s (the line tells how many drops it stood for). Thread-safe; share one instance
    between the decoders of a service to report its drops in one ServiceStatus.

    clock: monotonic seconds (inject a fake one in tests)."""

    def __init__(
        self,
        *,
        interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        logger: logging.Logger | None = None,
    ) -> None:
        if not interval_s >= 0:
            raise ValueError("interval_s must be >= 0")
        self.interval_s = float(interval_s)
        self.clock = clock
        self.logger = logger or _log
        self._counts: dict[str, int] = {}
        self._reasons: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._unlogged: dict[str, int] = {}
        self._lock = threading.Lock()

    def _slot(self, key) -> str:
        key = str(key)[:MAX_KEY_LEN]
        if key in self._counts or len(self._counts) < MAX_TRACKED_KEYS:
            return key
        return OTHER_KEYS

    def drop(self, key: str, kind: str, detail: str = "") -> None:
        """Count one dropped payload on key; kind: decode, size, type, invalid, error."""
        with self._lock:
            slot = self._slot(key)
            self._counts[slot] = self._counts.get(slot, 0) + 1
            self._reasons[kind] = self._reasons.get(kind, 0) + 1
            self._unlogged[slot] = self._unlogged.get(slot, 0) + 1
            now = self.clock()
            last = self._last_log.get(slot)
            if last is not None and now - last < self.interval_s:
                return
            self._last_log[slot] = now
            count = self._unlogged.pop(slot)
        self.logger.warning(
            "dropped %d payload(s) on %s since the last report; last: %s%s",
            count, slot or "<no key>", kind, f" ({detail})" if detail else "",
        )

    def count(self, key: str | None = None) -> int:
        """Drops on key (all keys if None)."""
        with self._lock:
            if key is None:
                return sum(self._counts.values())
            return self._counts.get(str(key)[:MAX_KEY_LEN], 0)

    def by_key(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def by_kind(self) -> dict[str, int]:
        with self._lock:
            return dict(self._reasons)


class Decoder(Generic[M]):
    """Decode payloads of one message type: ``decoder(payload, key) -> message or None``.

    None means the payload was dropped: counted in `drops` under the key and logged at a
    limited rate (see DropCounters). Never raises.

    encoding: if given to `decode`, the Zenoh encoding string of the sample; anything other
    than `encoding(message_type)` is a drop (pass it when every publisher sets it; ours do).
    allow_unknown_fields: accept our messages with fields this build does not know (for
    tolerant readers such as a recorder; never for commands).
    counters: a shared DropCounters; if None a new one with interval_s, clock and logger.
    """

    def __init__(
        self,
        message_type: type[M],
        *,
        counters: DropCounters | None = None,
        interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        logger: logging.Logger | None = None,
        allow_unknown_fields: bool = False,
        max_bytes: int = MAX_PAYLOAD_BYTES,
    ) -> None:
        full_name = message_type.DESCRIPTOR.full_name
        if full_name not in _VALIDATORS:
            raise ValueError(f"not a bus message type: {full_name}")
        self.message_type = message_type
        self.encoding = encoding(message_type)
        if counters is None:
            counters = DropCounters(interval_s=interval_s, clock=clock, logger=logger)
        self.drops = counters
        self.allow_unknown_fields = allow_unknown_fields
        self.max_bytes = max_bytes
        self._check = _VALIDATORS[full_name]
        self.accepted = 0

    def decode(self, payload, key: str = "", encoding: str | None = None) -> M | None:
        """The message in payload (bytes-like, or an object with to_bytes() such as zenoh's
        ZBytes), or None if it was dropped."""
        name = self.message_type.DESCRIPTOR.name
        try:
            if encoding is not None and str(encoding) != self.encoding:
                self.drops.drop(key, "type", f"encoding {str(encoding)[:80]!r}, expected {name}")
                return None
            to_bytes = getattr(payload, "to_bytes", None)
            data = to_bytes() if callable(to_bytes) else payload
            if len(data) > self.max_bytes:
                self.drops.drop(key, "size", f"{len(data)} bytes")
                return None
            msg = self.message_type()
            try:
                msg.ParseFromString(data)
            except DecodeError as exc:
                self.drops.drop(key, "decode", f"not a {name}: {exc}")
                return None
            reason = _header(msg) or self._check(msg)
            if reason is None and not self.allow_unknown_fields:
                found = unknown_fields(msg)
                if found:
                    reason = f"unknown fields in {found} (another message type?)"
            if reason is not None:
                self.drops.drop(key, "invalid", f"{name}: {reason}")
                return None
        except Exception as exc:  # whatever the payload, never take the service down
            with contextlib.suppress(Exception):  # nor may a broken clock or logger
                self.drops.drop(key, "error", f"{type(exc).__name__}: {exc}")
            return None
        self.accepted += 1
        return msg

    __call__ = decode


def decoder_for_key(key_expr: str, counters: DropCounters | None = None, **kwargs) -> Decoder:
    """A Decoder of the message type of a concrete key (message_type_for_key)."""
    return Decoder(message_type_for_key(key_expr), counters=counters, **kwargs)
