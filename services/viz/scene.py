"""The bus in Foxglove's own schemas: a 3D scene, the camera image and plottable estimates.

`FoxgloveScene` (a node class, no I/O) turns bus messages of one vehicle into Foxglove
messages, for the recorder (extra channels next to the raw ones, so a recording opens in
Foxglove as a scene) and for the live `viz` service (the same messages over foxglove-sdk's
WebSocket server). Channels (``V`` the vehicle id):

- ``/tf`` (foxglove.FrameTransforms): ``world`` (ENU, the bus's world frame) -> ``V`` (the UAV,
  at its UavState position; the simulator has no attitude, so no rotation) -> ``V/camera``
  (the optical frame of frames.py: x east, y south, z down, a half turn about x), at most
  ``tf_hz`` in stamp time;
- ``/V/camera/image`` and ``/V/camera/calibration`` (foxglove.CameraCalibration): the image
  of CameraImage and the embedded calibration, with frame_id ``V/camera``, so the 3D panel
  draws the camera frustum and projects the scene into the image. The image is a
  foxglove.CompressedImage, JPEG at ``jpeg_quality`` (``image_format = "jpeg"``, the default:
  a viewing copy about a tenth of the raw size, whatever MCAP chunk it lands in; the bus
  channel keeps the exact pixels), or the embedded foxglove.RawImage as is
  (``image_format = "raw"``, and always for encodings JPEG cannot hold: 16-bit, float,
  Bayer, YUV);
- ``/V/scene`` (foxglove.SceneUpdate), entities in ``world`` unless said otherwise:

  - ``V/body`` a box in frame ``V`` (frame locked), ``V/path`` the UAV path (a point every
    ``path_step_m``, the last ``path_points``), ``V/footprint`` the camera's field of view on
    the ground z = 0 (rays from the camera centre and the footprint's outline, from the last
    calibration), at most ``scene_hz``;
  - ``V/force`` the assistive force F_a of (12) as an arrow from the UAV, ``arrow_m_per_n``
    metres per newton (an arrow of zero length when F_a = 0), one per AssistiveForce;
  - ``V/map`` every feature of the FeatureMap (Alg. 2) as the ellipsoid of its world
    covariance at ``n_sigma`` standard deviations (principal axes from the eigenvectors;
    tracked features orange, lost ones blue), and ``V/map/ids`` their ids as text;
  - ``V/truth`` the simulator's true features (uav-sim/truth) as small grey cubes;
  - for the fleet (``V`` = ``fleet``): ``fleet/map`` the merged FleetMap's ellipsoids coloured
    by how many vehicles hold each feature (one orange, two green, three or more purple),
    ``fleet`` the group centre (fleet/group/state) and ``fleet/force`` the group force;

- ``/V/estimation`` (JSON, with a JSON Schema): per FeatureMap, numbers to plot: features
  mapped and tracked, and, with the truth, chi_tot = sum over the tracked features of
  |chi_hat_i - 1/|p_i - p_uav|| (p_uav interpolated at the map's stamp) and the map's RMSE.

Every Foxglove message carries the source message's header stamp; the caller logs it at the
source message's log time. `wanted(topic)` says whether anybody takes a channel: the camera
image, the one costly conversion (a JPEG or a copy of the pixels), is made only then (the viz
service asks whether a Foxglove client subscribed; a recorder always wants it).
"""

from __future__ import annotations

import functools
import json
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message
from scipy.spatial.transform import Rotation

from activeteleop.protocol import codec, frames, keys, messages
from activeteleop.protocol.descriptors import descriptor_set
from activeteleop.protocol.generated import messages_pb2 as pb

WORLD_FRAME = "world"
IMAGE_FORMATS = ("jpeg", "raw")
#: RawImage encodings JPEG can hold, and the OpenCV conversion to BGR (None: mono as is).
_JPEG_CONVERSIONS = {"rgb8": cv2.COLOR_RGB2BGR, "bgr8": None, "8UC3": None, "mono8": None,
                     "8UC1": None, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR}
PROTOBUF = "protobuf"
JSON = "json"
NS = 1_000_000_000

#: The camera's orientation in the UAV's (world-aligned) frame, frames.R_WORLD_FROM_CAMERA (a
#: half turn about x), as a quaternion (x, y, z, w).
CAMERA_IN_UAV = tuple(float(q) for q in Rotation.from_matrix(frames.R_WORLD_FROM_CAMERA).as_quat())

ESTIMATION_SCHEMA = {
    "type": "object",
    "title": "activeteleop.Estimation",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                       "nsec": {"type": "integer"}}},
        "features": {"type": "integer", "description": "features in the map"},
        "tracked": {"type": "integer", "description": "features in the last image"},
        # plain types (Lichtblick decodes no ["number", "null"]): an unknown figure is absent
        "chi_tot_per_m": {"type": "number",
                          "description": "sum over tracked features of |chi_hat - chi|, 1/m"},
        "map_rmse_m": {"type": "number",
                       "description": "RMS world position error of the mapped features, m"},
        "reinitialisations_neighbours": {"type": "integer"},
        "reinitialisations_gps": {"type": "integer"},
    },
}


@dataclass(frozen=True)
class SceneConfig:
    tf_hz: float = 50.0
    scene_hz: float = 10.0
    path_step_m: float = 0.25
    path_points: int = 4000
    arrow_m_per_n: float = 4.0
    n_sigma: float = 2.0
    min_ellipsoid_m: float = 0.05
    max_ellipsoid_m: float = 50.0
    body_size_m: tuple[float, float, float] = (0.8, 0.8, 0.25)
    truth_size_m: float = 0.6
    uav_history_s: float = 5.0
    stale_after_s: float = 1.0
    image_format: str = "jpeg"
    jpeg_quality: int = 90

    def __post_init__(self) -> None:
        if self.image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {', '.join(IMAGE_FORMATS)}, "
                             f"got {self.image_format!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")


@dataclass(frozen=True)
class FoxgloveMessage:
    """One message for a Foxglove channel: topic, schema (name, encoding, data) and payload."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    payload: bytes


@functools.cache
def protobuf_channel(message_type: type[Message]) -> tuple[str, str, bytes, str]:
    """(schema name, schema encoding, FileDescriptorSet, message encoding) of a Foxglove type."""
    return (message_type.DESCRIPTOR.full_name, PROTOBUF,
            descriptor_set([message_type.DESCRIPTOR.file]), PROTOBUF)


def estimation_channel() -> tuple[str, str, bytes, str]:
    return ("activeteleop.Estimation", "jsonschema",
            json.dumps(ESTIMATION_SCHEMA, sort_keys=True).encode(), JSON)


def _message(topic: str, msg: Message) -> FoxgloveMessage:
    return FoxgloveMessage(topic, *protobuf_channel(type(msg)), msg.SerializeToString())


def _color(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r, g=g, b=b, a=a)


TRACKED_COLOR = (1.0, 0.55, 0.0, 0.55)
LOST_COLOR = (0.25, 0.45, 1.0, 0.35)
TRUTH_COLOR = (0.6, 0.6, 0.6, 1.0)
#: A fleet map's features by how many vehicles hold them: one, two, three or more.
CONTRIBUTOR_COLORS = ((1.0, 0.55, 0.0, 0.55), (0.1, 0.75, 0.3, 0.55), (0.7, 0.3, 0.9, 0.6))
FORCE_COLOR = (0.9, 0.1, 0.1, 1.0)
PATH_COLOR = (0.1, 0.7, 0.2, 1.0)
FOOTPRINT_COLOR = (1.0, 1.0, 0.2, 0.8)
BODY_COLOR = (0.15, 0.15, 0.15, 1.0)


def _pose(position=(0.0, 0.0, 0.0), quaternion=(0.0, 0.0, 0.0, 1.0)) -> Pose:
    x, y, z, w = (float(q) for q in quaternion)
    return Pose(position=Vector3(x=float(position[0]), y=float(position[1]),
                                 z=float(position[2])),
                orientation=Quaternion(x=x, y=y, z=z, w=w))


def covariance_ellipsoids(covariances: np.ndarray, n_sigma: float, min_size: float = 0.0,
                          max_size: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """(quaternions (N, 4) x y z w, diameters (N, 3)) of the n_sigma ellipsoids of (N, 3, 3)
    covariances: principal axes along the eigenvectors (a proper rotation), diameters
    2 n_sigma sqrt(eigenvalue), clipped to [min_size, max_size] (Foxglove cannot draw 0)."""
    cov = 0.5 * (covariances + np.swapaxes(covariances, 1, 2))
    values, vectors = np.linalg.eigh(cov)
    flip = np.linalg.det(vectors) < 0
    vectors[flip, :, 0] *= -1.0
    sizes = 2.0 * n_sigma * np.sqrt(np.clip(values, 0.0, None))
    quats = Rotation.from_matrix(vectors).as_quat() if len(cov) else np.zeros((0, 4))
    return quats, np.clip(sizes, min_size, max_size)


def ground_footprint(position: np.ndarray, K: np.ndarray, width: int, height: int
                     ) -> np.ndarray | None:
    """The four corners (4, 3) on the ground z = 0 of the image of a downward camera at
    `position` (world ENU) with intrinsics K, or None above no ground (z <= 0)."""
    if not position[2] > 0:
        return None
    corners = np.array([[0.0, 0.0, 1.0], [width, 0.0, 1.0], [width, height, 1.0],
                        [0.0, height, 1.0]])
    rays_c = np.linalg.solve(K, corners.T).T                 # z_C = 1
    rays_w = frames.camera_to_world(rays_c)                  # z_W = -1 per ray
    return position + position[2] * rays_w


def interpolate_position(stamps: np.ndarray, positions: np.ndarray, t_ns: int) -> np.ndarray:
    """The position at t_ns, linear between the samples around it (held beyond them)."""
    if len(stamps) == 1:
        return positions[0]
    t = float(t_ns)
    return np.array([np.interp(t, stamps.astype(float), positions[:, k]) for k in range(3)])


def estimation_figures(fmap: messages.FeatureMapArrays, truth: np.ndarray | None,
                       p_uav: np.ndarray | None) -> dict[str, float | int | None]:
    """The numbers of the /V/estimation channel for one map (see the module doc)."""
    out: dict[str, float | int | None] = {
        "features": int(fmap.ids.size), "tracked": int(fmap.tracked.sum()),
        "chi_tot_per_m": None, "map_rmse_m": None,
        "reinitialisations_neighbours": int(fmap.reinitialisations_neighbours),
        "reinitialisations_gps": int(fmap.reinitialisations_gps),
    }
    if truth is None or fmap.ids.size == 0:
        return out
    known = fmap.ids < len(truth)
    known[known] = np.isfinite(truth[fmap.ids[known]]).all(axis=1)
    if not known.any():
        return out
    true = truth[fmap.ids[known]]
    err = np.linalg.norm(fmap.positions[known] - true, axis=1)
    out["map_rmse_m"] = float(np.sqrt(np.mean(err ** 2)))
    if p_uav is not None:
        tracked = fmap.tracked[known]
        chi_true = 1.0 / np.linalg.norm(true[tracked] - p_uav, axis=1)
        out["chi_tot_per_m"] = float(np.abs(fmap.inverse_depth[known][tracked]
                                            - chi_true).sum())
    return out


class FoxgloveScene:
    """Bus messages of one vehicle -> Foxglove messages (see the module doc)."""

    def __init__(self, vehicle: str = "uav1", config: SceneConfig | None = None,
                 counters: codec.DropCounters | None = None,
                 wanted: Callable[[str], bool] = lambda topic: True) -> None:
        self.vehicle = vehicle
        self.wanted = wanted
        self.config = config or SceneConfig()
        self.body_frame = vehicle
        self.camera_frame = f"{vehicle}/camera"
        self.topics = {name: f"/{vehicle}/{name}" for name in
                       ("scene", "camera/image", "camera/calibration", "estimation")}
        self.topics["tf"] = "/tf"
        self.counters = codec.DropCounters() if counters is None else counters
        self._decoders: dict[str, codec.Decoder | None] = {}
        self._uav: deque[tuple[int, np.ndarray]] = deque()
        self._path: list[np.ndarray] = []
        self._calibration: tuple[np.ndarray, int, int] | None = None
        self._truth: np.ndarray | None = None
        self._next_tf_ns = 0
        self._next_scene_ns = 0
        self._stale_shown = False

    # ---- staleness -------------------------------------------------------------------------

    def staleness(self, now_ns: int) -> list[FoxgloveMessage]:
        """Once the vehicle's state is older than stale_after_s: a grey label at its last
        position saying how old everything shown is (again at each call, with the age); when
        the state is fresh again, the label's deletion. The live viz calls it twice a second,
        so that Foxglove does not show stale values as live (issue 25)."""
        if not self._uav:
            return []
        last_ns, p = self._uav[-1]
        age_s = (now_ns - last_ns) / NS
        if age_s <= self.config.stale_after_s:
            if not self._stale_shown:
                return []
            self._stale_shown = False
            return [_message(self.topics["scene"], SceneUpdate(deletions=[SceneEntityDeletion(
                timestamp=messages.timestamp(now_ns), type=SceneEntityDeletion.MATCHING_ID,
                id=f"{self.vehicle}/stale")]))]
        self._stale_shown = True
        text = TextPrimitive(pose=_pose(p + np.array([0.0, 0.0, 2.0])), billboard=True,
                             font_size=16.0, scale_invariant=True, color=_color(0.6, 0.6, 0.6),
                             text=f"{self.vehicle}: no state for {age_s:.0f} s (what is shown "
                                  "is that old)")
        return [_message(self.topics["scene"], SceneUpdate(entities=[
            self._entity(now_ns, "stale", texts=[text])]))]

    # ---- input -----------------------------------------------------------------------------

    def on_payload(self, key: str, payload: bytes) -> list[FoxgloveMessage]:
        """A raw bus sample: decoded (invalid ones counted in `counters` and dropped) and
        converted; keys of other vehicles or without a scene are ignored."""
        decoder = self._decoders.get(key, ...)
        if decoder is ...:
            decoder = None
            try:
                vehicle, _, _ = keys.parse(key)
                if vehicle == self.vehicle:
                    mtype = codec.message_type_for_key(key)
                    if mtype in _HANDLERS:
                        decoder = codec.Decoder(mtype, counters=self.counters)
            except ValueError:
                decoder = None
            self._decoders[key] = decoder
        if decoder is None:
            return []
        msg = decoder(payload, key=key)
        return [] if msg is None else self.on_message(msg)

    def on_message(self, msg: Message) -> list[FoxgloveMessage]:
        """A decoded, valid bus message of this vehicle."""
        handler = _HANDLERS.get(type(msg))
        return [] if handler is None else handler(self, msg)

    # ---- handlers --------------------------------------------------------------------------

    def _on_uav(self, msg: pb.UavState) -> list[FoxgloveMessage]:
        c = self.config
        t = msg.header.stamp_ns
        p = messages.vector(msg.position_m)
        self._uav.append((t, p))
        while self._uav and self._uav[0][0] < t - c.uav_history_s * NS:
            self._uav.popleft()
        if not self._path or np.linalg.norm(p - self._path[-1]) >= c.path_step_m:
            self._path.append(p)
            del self._path[:-c.path_points]
        out = []
        if t >= self._next_tf_ns:
            self._next_tf_ns = max(self._next_tf_ns + round(NS / c.tf_hz), t)
            out.append(_message(self.topics["tf"], self._transforms(t, p)))
        if t >= self._next_scene_ns:
            self._next_scene_ns = max(self._next_scene_ns + round(NS / c.scene_hz), t)
            out.append(_message(self.topics["scene"], self._vehicle_entities(t, p)))
        return out

    def _transforms(self, t: int, p: np.ndarray) -> FrameTransforms:
        ts = messages.timestamp(t)
        return FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id=WORLD_FRAME,
                           child_frame_id=self.body_frame,
                           translation=Vector3(x=p[0], y=p[1], z=p[2]),
                           rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
            FrameTransform(timestamp=ts, parent_frame_id=self.body_frame,
                           child_frame_id=self.camera_frame, translation=Vector3(),
                           rotation=Quaternion(x=CAMERA_IN_UAV[0], y=CAMERA_IN_UAV[1],
                                               z=CAMERA_IN_UAV[2], w=CAMERA_IN_UAV[3])),
        ])

    def _entity(self, t: int, name: str, frame: str = WORLD_FRAME, **kw) -> SceneEntity:
        return SceneEntity(timestamp=messages.timestamp(t), frame_id=frame,
                           id=f"{self.vehicle}/{name}" if name else self.vehicle, **kw)

    def _vehicle_entities(self, t: int, p: np.ndarray) -> SceneUpdate:
        c = self.config
        sx, sy, sz = c.body_size_m
        body = self._entity(t, "body", self.body_frame, frame_locked=True, cubes=[
            CubePrimitive(pose=_pose(), size=Vector3(x=sx, y=sy, z=sz),
                          color=_color(*BODY_COLOR))])
        path = self._entity(t, "path", lines=[LinePrimitive(
            type=LinePrimitive.LINE_STRIP, pose=_pose(), thickness=2.0, scale_invariant=True,
            points=[Point3(x=q[0], y=q[1], z=q[2]) for q in [*self._path, p]],
            color=_color(*PATH_COLOR))])
        entities = [body, path]
        if self._calibration is not None:
            K, w, h = self._calibration
            corners = ground_footprint(p, K, w, h)
            if corners is not None:
                pts = [Point3(x=q[0], y=q[1], z=q[2]) for q in corners]
                centre = Point3(x=p[0], y=p[1], z=p[2])
                rays = [pt for corner in pts for pt in (centre, corner)]
                entities.append(self._entity(t, "footprint", lines=[
                    LinePrimitive(type=LinePrimitive.LINE_LOOP, pose=_pose(), thickness=2.0,
                                  scale_invariant=True, points=pts,
                                  color=_color(*FOOTPRINT_COLOR)),
                    LinePrimitive(type=LinePrimitive.LINE_LIST, pose=_pose(), thickness=1.0,
                                  scale_invariant=True, points=rays,
                                  color=_color(*FOOTPRINT_COLOR))]))
        return SceneUpdate(entities=entities)

    def _on_force(self, msg: pb.AssistiveForce) -> list[FoxgloveMessage]:
        if not self._uav:
            return []
        c = self.config
        t = msg.header.stamp_ns
        f = messages.vector(msg.f_a_n)
        p = self._uav[-1][1]
        yaw = math.atan2(f[1], f[0])
        length = c.arrow_m_per_n * float(np.hypot(*f))
        arrow = ArrowPrimitive(pose=_pose(p, (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))),
                               shaft_length=0.7 * length, shaft_diameter=0.15,
                               head_length=0.3 * length, head_diameter=0.4,
                               color=_color(*FORCE_COLOR))
        return [_message(self.topics["scene"], SceneUpdate(entities=[
            self._entity(t, "force", arrows=[arrow])]))]

    def _on_calibration(self, msg: pb.CameraCalibration) -> list[FoxgloveMessage]:
        K, _ = messages.intrinsics(msg)
        cal = msg.calibration
        self._calibration = (K, int(cal.width), int(cal.height))
        out = CameraCalibration()
        out.CopyFrom(cal)
        out.frame_id = self.camera_frame
        return [_message(self.topics["camera/calibration"], out)]

    def _on_image(self, msg: pb.CameraImage) -> list[FoxgloveMessage]:
        if not self.wanted(self.topics["camera/image"]):
            return []                   # nobody views it: no JPEG, no copy
        c = self.config
        conversion = _JPEG_CONVERSIONS.get(msg.image.encoding, ...)
        if c.image_format == "jpeg" and conversion is not ...:
            pixels = messages.image_array(msg)
            if conversion is not None:
                pixels = cv2.cvtColor(pixels, conversion)
            ok, data = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, c.jpeg_quality])
            if ok:
                return [_message(self.topics["camera/image"], CompressedImage(
                    timestamp=msg.image.timestamp, frame_id=self.camera_frame,
                    data=data.tobytes(), format="jpeg"))]
        out = RawImage()
        out.CopyFrom(msg.image)
        out.frame_id = self.camera_frame
        return [_message(self.topics["camera/image"], out)]

    def _on_truth(self, msg: pb.FeatureTruth) -> list[FoxgloveMessage]:
        ids, positions = messages.feature_truth_arrays(msg)
        dense = np.full((int(ids.max()) + 1 if ids.size else 0, 3), np.nan)
        dense[ids] = positions
        self._truth = dense
        s = self.config.truth_size_m
        cubes = [CubePrimitive(pose=_pose(q), size=Vector3(x=s, y=s, z=s),
                               color=_color(*TRUTH_COLOR)) for q in positions]
        return [_message(self.topics["scene"], SceneUpdate(entities=[
            self._entity(msg.header.stamp_ns, "truth", cubes=cubes)]))]

    def _map_entities(self, t: int, ids: np.ndarray, positions: np.ndarray,
                      covariances: np.ndarray, colors: list[Color]) -> SceneUpdate:
        """The ellipsoids (`colors`, one per feature) and ids of a map as V/map, V/map/ids."""
        c = self.config
        quats, sizes = covariance_ellipsoids(covariances, c.n_sigma, c.min_ellipsoid_m,
                                             c.max_ellipsoid_m)
        spheres = [SpherePrimitive(pose=_pose(p, q), size=Vector3(x=d[0], y=d[1], z=d[2]),
                                   color=color)
                   for p, q, d, color in zip(positions, quats, sizes, colors, strict=True)]
        white = _color(1.0, 1.0, 1.0)
        texts = [TextPrimitive(pose=_pose(p + np.array([0.0, 0.0, 1.0])), billboard=True,
                               font_size=12.0, scale_invariant=True, color=white,
                               text=str(int(i)))
                 for p, i in zip(positions, ids, strict=True)]
        return SceneUpdate(entities=[self._entity(t, "map", spheres=spheres),
                                     self._entity(t, "map/ids", texts=texts)])

    def _on_fleet_map(self, msg: pb.FleetMap) -> list[FoxgloveMessage]:
        """The fleet's merged map (services/map): ellipsoids coloured by how many vehicles
        hold each feature (CONTRIBUTOR_COLORS)."""
        fmap = messages.fleet_map_arrays(msg)
        palette = [_color(*rgba) for rgba in CONTRIBUTOR_COLORS]
        counts = fmap.contributors.sum(axis=1) if fmap.ids.size else np.zeros(0, int)
        colors = [palette[min(int(k), len(palette)) - 1] for k in counts]
        return [_message(self.topics["scene"], self._map_entities(
            msg.header.stamp_ns, fmap.ids, fmap.positions, fmap.covariances, colors))]

    def _on_map(self, msg: pb.FeatureMap) -> list[FoxgloveMessage]:
        t = msg.header.stamp_ns
        fmap = messages.feature_map_arrays(msg)
        tracked, lost = _color(*TRACKED_COLOR), _color(*LOST_COLOR)
        scene = self._map_entities(t, fmap.ids, fmap.positions, fmap.covariances,
                                   [tracked if on else lost for on in fmap.tracked])
        p_uav = None
        if self._uav:
            stamps = np.array([s for s, _ in self._uav])
            p_uav = interpolate_position(stamps, np.array([q for _, q in self._uav]), t)
        figures = estimation_figures(fmap, self._truth, p_uav)
        ts = messages.timestamp(t)
        figures = {"timestamp": {"sec": ts.seconds, "nsec": ts.nanos},
                   **{k: v for k, v in figures.items() if v is not None}}
        return [_message(self.topics["scene"], scene),
                FoxgloveMessage(self.topics["estimation"], *estimation_channel(),
                                json.dumps(figures).encode())]


_HANDLERS = {
    pb.UavState: FoxgloveScene._on_uav,
    pb.AssistiveForce: FoxgloveScene._on_force,
    pb.CameraCalibration: FoxgloveScene._on_calibration,
    pb.CameraImage: FoxgloveScene._on_image,
    pb.FeatureTruth: FoxgloveScene._on_truth,
    pb.FeatureMap: FoxgloveScene._on_map,
    pb.FleetMap: FoxgloveScene._on_fleet_map,
}


class FoxgloveScenes:
    """One FoxgloveScene per vehicle, made when a vehicle's first message arrives; payloads
    that do not decode are counted in `counters` (shared by every vehicle's scene)."""

    def __init__(self, config: SceneConfig | None = None,
                 counters: codec.DropCounters | None = None,
                 wanted: Callable[[str], bool] = lambda topic: True) -> None:
        self.config = config
        self.counters = codec.DropCounters() if counters is None else counters
        self.wanted = wanted
        self.scenes: dict[str, FoxgloveScene] = {}

    def on_payload(self, key: str, payload: bytes) -> list[FoxgloveMessage]:
        try:
            vehicle = keys.parse(key)[0]
        except ValueError:
            return []
        scene = self.scenes.get(vehicle)
        if scene is None:
            scene = self.scenes[vehicle] = FoxgloveScene(vehicle, self.config, self.counters,
                                                         self.wanted)
        return scene.on_payload(key, payload)

    def staleness(self, now_ns: int) -> list[FoxgloveMessage]:
        """Every vehicle's FoxgloveScene.staleness."""
        return [m for scene in self.scenes.values() for m in scene.staleness(now_ns)]

    def drops(self) -> int:
        return self.counters.count()
