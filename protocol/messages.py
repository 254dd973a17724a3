"""Build bus messages from numpy values and read numpy values back (schemas: codec.py).

Builders take the Header first (``HeaderStamper.header(stamp_ns)``) and the node's arrays in the
nodes' own conventions (world ENU, camera frame x east / y south / z down, SI); readers return
float64 / int64 arrays. Time: nodes use float seconds, the bus int ns (`nanoseconds`, `seconds`).
Builders do not validate: `codec.encode` does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp

from activeteleop.protocol.generated import messages_pb2 as pb

#: frame_id of the camera's images and calibration (the camera frame of frames.py).
CAMERA_FRAME_ID = "camera"


def nanoseconds(t_s: float) -> int:
    """Seconds (float) to the bus's int ns, rounded to the nearest ns."""
    return round(t_s * 1e9)


def seconds(stamp_ns: int) -> float:
    """The bus's int ns to float seconds, correctly rounded (stamp_ns / 1e9, exactly the
    lockstep runtime's clock, so offline replay of a lockstep recording reproduces it)."""
    return int(stamp_ns) / 1_000_000_000


def timestamp(stamp_ns: int) -> Timestamp:
    """A google.protobuf.Timestamp (used inside the Foxglove messages) of stamp_ns."""
    s, ns = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(seconds=s, nanos=ns)


def _flat(values, length: int | None = None) -> list[float]:
    arr = np.asarray(values, dtype=np.float64).ravel()
    if length is not None and arr.size != length:
        raise ValueError(f"expected {length} values, got {arr.size}")
    return arr.tolist()


def vector2(v) -> pb.Vector2:
    x, y = _flat(v, 2)
    return pb.Vector2(x=x, y=y)


def vector3(v) -> pb.Vector3:
    x, y, z = _flat(v, 3)
    return pb.Vector3(x=x, y=y, z=z)


def vector(msg: pb.Vector2 | pb.Vector3) -> np.ndarray:
    """(2,) or (3,) array of a Vector2 / Vector3."""
    if isinstance(msg, pb.Vector2):
        return np.array([msg.x, msg.y])
    return np.array([msg.x, msg.y, msg.z])


def matrix3(values) -> np.ndarray:
    """(3, 3) array of 9 row-major values."""
    return np.asarray(values, dtype=np.float64).reshape(3, 3)


# ---- builders ------------------------------------------------------------------------------

def velocity_command(header: pb.Header, v_s) -> pb.VelocityCommand:
    """v_s: planar world velocity (east, north), m/s."""
    return pb.VelocityCommand(header=header, v_s_mps=vector2(v_s))


def master_state(header: pb.Header, x_m, x_m_dot, r_m, f_m, *, feedback_enabled: bool,
                 force_fresh: bool, tank_level: float | None = None,
                 coupling_energy: float = 0.0, tank_available: float = 0.0,
                 force_stamp_ns: int = 0, force_received_ns: int = 0,
                 force_applied_ns: int = 0) -> pb.MasterState:
    """6-vectors of the device (m, rad; m/s, rad/s; N, N m); tank_level None: no tank; the
    force in effect: its stamp, its arrival and the tick that first applied it (0: none yet)."""
    return pb.MasterState(
        header=header, x_m=_flat(x_m, 6), x_m_dot=_flat(x_m_dot, 6), r_m=_flat(r_m, 6),
        f_m=_flat(f_m, 6), feedback_enabled=feedback_enabled, force_fresh=force_fresh,
        tank_enabled=tank_level is not None,
        tank_level=0.0 if tank_level is None else float(tank_level),
        coupling_energy=float(coupling_energy), tank_available=float(tank_available),
        force_stamp_ns=int(force_stamp_ns), force_received_ns=int(force_received_ns),
        force_applied_ns=int(force_applied_ns),
    )


def assistive_force(header: pb.Header, f_a, j_bar, features_in_view: int) -> pb.AssistiveForce:
    """F_a (N) and J_bar_v (m/s), planar world (east, north); header stamped with the image's
    stamp."""
    return pb.AssistiveForce(header=header, f_a_n=vector2(f_a), j_bar_mps=vector2(j_bar),
                             features_in_view=int(features_in_view))


def uav_state(header: pb.Header, position, velocity, altitude: float, *,
              hovering: bool) -> pb.UavState:
    """position (m) and velocity (m/s) world ENU (3,) or planar (2,) (then z = altitude, 0)."""
    position = np.asarray(position, dtype=np.float64)
    velocity = np.asarray(velocity, dtype=np.float64)
    if position.shape == (2,):
        position = np.append(position, altitude)
    if velocity.shape == (2,):
        velocity = np.append(velocity, 0.0)
    mode = pb.FLIGHT_MODE_HOVER if hovering else pb.FLIGHT_MODE_VELOCITY
    return pb.UavState(header=header, position_m=vector3(position),
                       velocity_mps=vector3(velocity), altitude_m=float(altitude), mode=mode)


def gps_fix(header: pb.Header, position, covariance) -> pb.GpsFix:
    """position world ENU (m); covariance (3, 3) m^2, or a scalar variance (times I3)."""
    return pb.GpsFix(header=header, position_m=vector3(position),
                     position_covariance_m2=_covariance9(covariance))


def velocity_measurement(header: pb.Header, velocity, covariance) -> pb.VelocityMeasurement:
    """velocity world ENU (m/s); covariance (3, 3) (m/s)^2, or a scalar variance (times I3)."""
    return pb.VelocityMeasurement(header=header, velocity_mps=vector3(velocity),
                                  velocity_covariance_m2ps2=_covariance9(covariance))


def _covariance9(covariance) -> list[float]:
    c = np.asarray(covariance, dtype=np.float64)
    if c.ndim == 0:
        c = c * np.eye(3)
    return _flat(c, 9)


def bearings(header: pb.Header, feature_ids, unit_bearings, image_seq: int = 0) -> pb.Bearings:
    """feature_ids (M,) ints in [0, 65535]; unit_bearings (M, 3) camera frame; header stamped
    with the image's stamp."""
    ids = np.asarray(feature_ids, dtype=np.int64).ravel()
    s = np.asarray(unit_bearings, dtype=np.float64).reshape(-1, 3)
    if s.shape[0] != ids.size:
        raise ValueError(f"{ids.size} ids but {s.shape[0]} bearings")
    return pb.Bearings(header=header, feature_ids=ids.tolist(), bearings=s.ravel().tolist(),
                       image_seq=int(image_seq))


def camera_calibration(
    header: pb.Header, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
    distortion=(), distortion_model: str | None = None,
) -> pb.CameraCalibration:
    """Pinhole intrinsics (px). distortion: OpenCV coefficients k1 k2 p1 p2 k3 ("plumb_bob",
    the default model when given) or 8 of "rational_polynomial"; empty: no distortion."""
    D = _flat(distortion)
    if distortion_model is None:
        distortion_model = {0: "", 5: "plumb_bob", 8: "rational_polynomial"}.get(len(D))
        if distortion_model is None:
            raise ValueError(f"give distortion_model for {len(D)} distortion coefficients")
    K = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    P = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    calibration = CameraCalibration(
        timestamp=timestamp(header.stamp_ns), frame_id=CAMERA_FRAME_ID, width=int(width),
        height=int(height), distortion_model=distortion_model, D=D, K=_flat(K),
        R=_flat(np.eye(3)), P=_flat(P),
    )
    return pb.CameraCalibration(header=header, calibration=calibration)


def intrinsics(msg: pb.CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), D (k,)) of a calibration, as OpenCV takes them."""
    return matrix3(msg.calibration.K), np.asarray(msg.calibration.D, dtype=np.float64)


#: numpy layout of the RawImage encodings: (dtype, channels).
IMAGE_LAYOUTS = {
    "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "mono16": ("<u2", 1), "16UC1": ("<u2", 1),
    "rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "8UC3": (np.uint8, 3),
    "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4), "32FC1": ("<f4", 1),
}


def camera_image(header: pb.Header, pixels: np.ndarray, encoding: str) -> pb.CameraImage:
    """pixels: (H, W) or (H, W, C) array matching encoding (e.g. "rgb8" (H, W, 3) uint8,
    "mono8" (H, W) uint8); header stamped with the exposure time."""
    dtype, channels = IMAGE_LAYOUTS[encoding]
    arr = np.ascontiguousarray(pixels, dtype=dtype)
    if arr.ndim == 2 and channels == 1:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != channels:
        raise ValueError(f"{encoding} needs (H, W, {channels}) pixels, got {pixels.shape}")
    height, width = arr.shape[:2]
    image = RawImage(
        timestamp=timestamp(header.stamp_ns), frame_id=CAMERA_FRAME_ID, width=width,
        height=height, encoding=encoding, step=width * channels * arr.itemsize,
        data=arr.tobytes(),
    )
    return pb.CameraImage(header=header, image=image)


def camera_jpeg(header: pb.Header, jpeg: bytes) -> pb.CameraJpeg:
    """A JPEG of the camera image stamped with its exposure time (preview/image)."""
    image = CompressedImage(timestamp=timestamp(header.stamp_ns), frame_id=CAMERA_FRAME_ID,
                            format="jpeg", data=bytes(jpeg))
    return pb.CameraJpeg(header=header, image=image)


def image_array(msg: pb.CameraImage) -> np.ndarray:
    """(H, W) or (H, W, C) read-only view of the pixels of a (validated) image."""
    im = msg.image
    dtype, channels = IMAGE_LAYOUTS[im.encoding]
    itemsize = np.dtype(dtype).itemsize
    rows = np.frombuffer(im.data, dtype=np.uint8).reshape(im.height, im.step)
    arr = rows[:, : im.width * channels * itemsize].view(dtype)
    arr = arr.reshape(im.height, im.width, channels)
    return arr[:, :, 0] if channels == 1 else arr


def feature_map(
    header: pb.Header, feature_ids, positions, covariances, tracked, inverse_depth,
    inverse_depth_var, reinitialisations_neighbours: int, reinitialisations_gps: int,
) -> pb.FeatureMap:
    """feature_ids (N,); positions (N, 3) world ENU m; covariances (N, 3, 3) m^2; tracked (N,)
    bool; inverse_depth (N,) 1/m and its variance (N,) 1/m^2; totals of re-initialisations."""
    ids = np.asarray(feature_ids, dtype=np.int64).ravel()
    n = ids.size
    status = np.where(np.asarray(tracked, dtype=bool).ravel(), pb.FEATURE_STATUS_TRACKED,
                      pb.FEATURE_STATUS_LOST)
    return pb.FeatureMap(
        header=header, feature_ids=ids.tolist(), positions_m=_flat(positions, 3 * n),
        covariances_m2=_flat(covariances, 9 * n), status=status.tolist(),
        inverse_depth_per_m=_flat(inverse_depth, n),
        inverse_depth_var_per_m2=_flat(inverse_depth_var, n),
        reinitialisations_neighbours=int(reinitialisations_neighbours),
        reinitialisations_gps=int(reinitialisations_gps),
    )


@dataclass(frozen=True)
class FeatureMapArrays:
    ids: np.ndarray
    positions: np.ndarray
    covariances: np.ndarray
    tracked: np.ndarray
    inverse_depth: np.ndarray
    inverse_depth_var: np.ndarray
    reinitialisations_neighbours: int
    reinitialisations_gps: int


def feature_map_arrays(msg: pb.FeatureMap) -> FeatureMapArrays:
    """The arrays of a (validated) FeatureMap: ids (N,), positions (N, 3), covariances
    (N, 3, 3), tracked (N,) bool, inverse depth and variance (N,)."""
    return FeatureMapArrays(
        ids=np.asarray(msg.feature_ids, dtype=np.int64),
        positions=np.asarray(msg.positions_m, dtype=np.float64).reshape(-1, 3),
        covariances=np.asarray(msg.covariances_m2, dtype=np.float64).reshape(-1, 3, 3),
        tracked=np.asarray(msg.status, dtype=np.int64) == pb.FEATURE_STATUS_TRACKED,
        inverse_depth=np.asarray(msg.inverse_depth_per_m, dtype=np.float64),
        inverse_depth_var=np.asarray(msg.inverse_depth_var_per_m2, dtype=np.float64),
        reinitialisations_neighbours=msg.reinitialisations_neighbours,
        reinitialisations_gps=msg.reinitialisations_gps,
    )


#: Most vehicles a FleetMap holds: one bit of a uint32 contributors mask each.
MAX_FLEET_VEHICLES = 32
#: The fusions of the fleet's map by name (services/map/fusion.py's FUSIONS).
MAP_FUSIONS = {"independent": pb.MAP_FUSION_INDEPENDENT,
               "intersection": pb.MAP_FUSION_INTERSECTION}


def contributor_masks(contributors) -> np.ndarray:
    """(m,) int64 bitmasks of an (m, k) bool matrix: bit j set when column j is True."""
    c = np.asarray(contributors, dtype=bool)
    if c.ndim != 2:
        raise ValueError(f"contributors must be (features, vehicles), got shape {c.shape}")
    if c.shape[1] > MAX_FLEET_VEHICLES:
        raise ValueError(f"at most {MAX_FLEET_VEHICLES} vehicles in a FleetMap, got "
                         f"{c.shape[1]}")
    return (c.astype(np.int64) << np.arange(c.shape[1], dtype=np.int64)).sum(axis=1)


def fleet_map(header: pb.Header, merged, stamps_ns, fusion: str = "independent",
              stale=None) -> pb.FleetMap:
    """The fleet's map of a merge (services/map/fusion.py's MergedMap, or anything with its
    ids (m,), positions (m, 3) world ENU m, covariances (m, 3, 3) m^2, vehicles (k,) sorted and
    contributors (m, k) bool); stamps_ns (k,) the header stamps of the vehicles' maps merged;
    fusion a key of MAP_FUSIONS; stale (k,) bool (None: none stale). The header should be
    stamped with the newest of stamps_ns."""
    ids = np.asarray(merged.ids, dtype=np.int64).ravel()
    n = ids.size
    vehicles = [str(v) for v in merged.vehicles]
    k = len(vehicles)
    stamps = np.asarray(stamps_ns, dtype=np.int64).ravel()
    flags = np.zeros(k, dtype=bool) if stale is None else np.asarray(stale, dtype=bool).ravel()
    if stamps.size != k or flags.size != k:
        raise ValueError(f"{k} vehicles but {stamps.size} stamps and {flags.size} stale flags")
    masks = contributor_masks(np.asarray(merged.contributors, dtype=bool).reshape(n, k))
    return pb.FleetMap(
        header=header, feature_ids=ids.tolist(), positions_m=_flat(merged.positions, 3 * n),
        covariances_m2=_flat(merged.covariances, 9 * n), vehicles=vehicles,
        contributors=masks.tolist(), fusion=MAP_FUSIONS[fusion],
        vehicle_map_stamps_ns=stamps.tolist(), vehicle_stale=flags.tolist(),
    )


@dataclass(frozen=True)
class FleetMapArrays:
    ids: np.ndarray
    positions: np.ndarray
    covariances: np.ndarray
    vehicles: tuple[str, ...]
    contributors: np.ndarray
    fusion: str
    stamps_ns: np.ndarray
    stale: np.ndarray

    def contributors_of(self, feature_id: int) -> tuple[str, ...]:
        """The vehicles whose maps hold feature_id (KeyError if the map has none)."""
        return contributors_of(self.ids, self.vehicles, self.contributors, feature_id)


def contributors_of(ids: np.ndarray, vehicles: tuple[str, ...], contributors: np.ndarray,
                    feature_id: int) -> tuple[str, ...]:
    """The vehicles whose maps hold feature_id, from a map's ids (m,), its vehicles (k,) and
    contributors (m, k) bool (KeyError if the map has no such feature)."""
    rows = np.flatnonzero(ids == feature_id)
    if rows.size == 0:
        raise KeyError(feature_id)
    return tuple(v for v, c in zip(vehicles, contributors[rows[0]], strict=True) if c)


def fleet_map_arrays(msg: pb.FleetMap) -> FleetMapArrays:
    """The arrays of a (validated) FleetMap: ids (m,), positions (m, 3), covariances (m, 3, 3),
    vehicles (k,), contributors (m, k) bool (as MergedMap's), the fusion's name, the vehicles'
    map stamps (k,) int64 ns and stale flags (k,) bool."""
    k = len(msg.vehicles)
    masks = np.asarray(msg.contributors, dtype=np.int64)
    fusion = {number: name for name, number in MAP_FUSIONS.items()}[msg.fusion]
    return FleetMapArrays(
        ids=np.asarray(msg.feature_ids, dtype=np.int64),
        positions=np.asarray(msg.positions_m, dtype=np.float64).reshape(-1, 3),
        covariances=np.asarray(msg.covariances_m2, dtype=np.float64).reshape(-1, 3, 3),
        vehicles=tuple(msg.vehicles),
        contributors=((masks[:, None] >> np.arange(k, dtype=np.int64)) & 1) == 1,
        fusion=fusion,
        stamps_ns=np.asarray(msg.vehicle_map_stamps_ns, dtype=np.int64),
        stale=np.asarray(msg.vehicle_stale, dtype=bool),
    )


def feature_truth(header: pb.Header, feature_ids, positions) -> pb.FeatureTruth:
    """feature_ids (N,); true positions (N, 3), world ENU, m."""
    ids = np.asarray(feature_ids, dtype=np.int64).ravel()
    return pb.FeatureTruth(header=header, feature_ids=ids.tolist(),
                           positions_m=_flat(positions, 3 * ids.size))


def feature_truth_arrays(msg: pb.FeatureTruth) -> tuple[np.ndarray, np.ndarray]:
    """(feature ids (N,) int64, true positions (N, 3)) of a (validated) FeatureTruth."""
    return (np.asarray(msg.feature_ids, dtype=np.int64),
            np.asarray(msg.positions_m, dtype=np.float64).reshape(-1, 3))


#: The operator's vehicle actions by name (`activeteleop vehicle ACTION`, the console's buttons).
VEHICLE_ACTIONS = {"arm": pb.VEHICLE_ACTION_ARM, "disarm": pb.VEHICLE_ACTION_DISARM,
                   "takeoff": pb.VEHICLE_ACTION_TAKEOFF, "engage": pb.VEHICLE_ACTION_ENGAGE,
                   "hold": pb.VEHICLE_ACTION_HOLD, "land": pb.VEHICLE_ACTION_LAND}


def vehicle_command(header: pb.Header, action: int, takeoff_altitude_m: float = 0.0
                    ) -> pb.VehicleCommand:
    """action: a pb.VEHICLE_ACTION_* value."""
    return pb.VehicleCommand(header=header, action=action,
                             takeoff_altitude_m=float(takeoff_altitude_m))


def operator_input(header: pb.Header, deflection, deadman: bool, pilot: str = "",
                   device: str = "") -> pb.OperatorInput:
    """deflection: east, north in the unit disc (virtual_master.py)."""
    return pb.OperatorInput(header=header, deflection=vector2(deflection), deadman=deadman,
                            pilot=pilot, device=device)


def device_state(header: pb.Header, x_m, x_m_dot, deadman: bool,
                 f_m_rendered=None) -> pb.DeviceState:
    """6-vectors of an external master (m, rad; m/s, rad/s); f_m_rendered N, N m (None: 0)."""
    f = np.zeros(6) if f_m_rendered is None else f_m_rendered
    return pb.DeviceState(header=header, x_m=_flat(x_m, 6), x_m_dot=_flat(x_m_dot, 6),
                          deadman=deadman, f_m_rendered=_flat(f, 6))


def device_force(header: pb.Header, f_m, hold_s: float) -> pb.DeviceForce:
    """F_m (6,) for an external master to render for at most hold_s after its receipt."""
    return pb.DeviceForce(header=header, f_m=_flat(f_m, 6), hold_s=float(hold_s))


def bearings_arrays(msg: pb.Bearings) -> tuple[np.ndarray, np.ndarray]:
    """(feature ids (M,) int64, unit bearings (M, 3)) of a (validated) Bearings message."""
    return (np.asarray(msg.feature_ids, dtype=np.int64),
            np.asarray(msg.bearings, dtype=np.float64).reshape(-1, 3))


def service_status(header: pb.Header, drops_by_key: dict[str, int]) -> pb.ServiceStatus:
    """drops_by_key: e.g. DropCounters.by_key()."""
    return pb.ServiceStatus(header=header, drops_by_key={k: int(v) for k, v in
                                                          drops_by_key.items()})
