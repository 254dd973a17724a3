"""Bus messages as ROS 2 messages: the conversion behind `activeteleop export ros2`.

`Ros2Converter` (a node class, no I/O) turns the decoded bus messages of one vehicle ``V``
into messages of rosbags' typestore of one ROS 2 distribution, on ROS-legal topics (letters,
digits, ``_`` and ``/``: the bus's ``uav-sim`` and ``vision`` segments are not topic names):

=============================  =====================================  ========================
bus key (``.../V/...``)        ROS 2 topic                            type
=============================  =====================================  ========================
``uav-sim/state``              ``/V/odom``, ``/tf``                   nav_msgs/Odometry,
                                                                      tf2_msgs/TFMessage
(first message)                ``/tf_static``                         tf2_msgs/TFMessage
``uav-sim/camera/image``       ``/V/camera/image_raw`` (or            sensor_msgs/Image (or
                               ``.../image_raw/compressed``)          CompressedImage, JPEG)
(with every image)             ``/V/camera/camera_info``              sensor_msgs/CameraInfo
``preview/image``              ``/V/camera/preview/compressed``       sensor_msgs/
                                                                      CompressedImage
``master/command``             ``/V/cmd_vel``                         geometry_msgs/
                                                                      TwistStamped
``estimator/force``            ``/V/assistive_force``                 geometry_msgs/
                                                                      WrenchStamped
``master/state``               ``/V/master/feedback_force``           geometry_msgs/
                                                                      WrenchStamped
``estimator/map``              ``/V/feature_map``                     visualization_msgs/
                                                                      MarkerArray
``uav-sim/truth``              ``/V/feature_truth``                   visualization_msgs/
                                                                      MarkerArray
=============================  =====================================  ========================

Frames follow REP 105 and REP 103: ``map`` is the bus's world frame (ENU, x east, y north, z
up); ``base_link`` is the UAV, at its UavState position; the bus carries no attitude of the
vehicle (the paper's camera is held level, frames.R_WORLD_FROM_CAMERA), so base_link keeps
the axes of map, and the velocity command, the assistive force F_a of (12) and the twist of
the odometry, all world ENU on the bus, are the same vectors in base_link. The camera's
``camera_optical_frame`` (z along the optical axis, x right, y down in the image) is the
optical frame of frames.py: a half turn about x from base_link, published once on
/tf_static. With several vehicles in one recording the frames of each are prefixed with its
id (``uav1/base_link``), `frames_for`; an id that is no ROS name (``uav1-ground``) becomes one
(``uav1_ground``, `ros_name`).

The feature map (Alg. 2) is a MarkerArray that replaces the previous one (a DELETEALL marker
first): an ellipsoid per feature at ``n_sigma`` standard deviations of its world covariance
(tracked features orange, lost ones blue, marker id = feature id) and its id as text; the
simulator's true features are one CUBE_LIST. The master's coupling force F_m = Q^T F_a of (13)
is a wrench in the device's frame ``master``. Every message carries its bus message's header
stamp.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from activeteleop.protocol import frames, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.viz.scene import (
    LOST_COLOR,
    TRACKED_COLOR,
    TRUTH_COLOR,
    covariance_ellipsoids,
)

ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
IMAGE_MODES = ("raw", "compressed")
#: compressed_image_transport's format string: the source encoding, then the JPEG's.
_JPEG_FORMATS = {"rgb8": "rgb8; jpeg compressed bgr8", "bgr8": "bgr8; jpeg compressed bgr8",
                 "mono8": "mono8; jpeg compressed mono8", "8UC1": "8UC1; jpeg compressed mono8",
                 "8UC3": "8UC3; jpeg compressed bgr8"}
_TO_BGR = {"rgb8": cv2.COLOR_RGB2BGR}
#: The camera's orientation in base_link (x, y, z, w): frames.R_WORLD_FROM_CAMERA.
CAMERA_IN_BASE = tuple(float(q) for q in
                       Rotation.from_matrix(frames.R_WORLD_FROM_CAMERA).as_quat())


@dataclass(frozen=True)
class Ros2Frames:
    map: str = "map"
    base_link: str = "base_link"
    camera: str = "camera_optical_frame"
    master: str = "master"


def ros_name(token: str) -> str:
    """A bus name (``uav1-ground``) as a ROS name token: ``-`` becomes ``_``, and a token that
    does not start with a letter gets one (``_1`` -> ``v_1``)."""
    name = re.sub(r"[^A-Za-z0-9_]", "_", token)
    return name if name[:1].isalpha() else f"v{name}"


def frames_for(vehicle: str, prefixed: bool) -> Ros2Frames:
    """The REP-105 frames of vehicle; prefixed (several vehicles in one bag): ``V/base_link``,
    ``V/camera_optical_frame``, ``V/master`` (map is shared)."""
    if not prefixed:
        return Ros2Frames()
    base, v = Ros2Frames(), ros_name(vehicle)
    return Ros2Frames(map=base.map, base_link=f"{v}/{base.base_link}",
                      camera=f"{v}/{base.camera}", master=f"{v}/{base.master}")


@dataclass(frozen=True)
class Ros2Message:
    topic: str
    msgtype: str
    message: Any        # an instance of the typestore's class of msgtype


class Ros2Converter:
    """Decoded bus messages of one vehicle -> ROS 2 messages (see the module doc).

    typestore: a rosbags Typestore of the target distribution (its message classes).
    images: ``raw`` (sensor_msgs/Image, the exact pixels) or ``compressed`` (JPEG at
    jpeg_quality, for encodings JPEG holds; others stay raw)."""

    def __init__(self, typestore: Any, vehicle: str = "uav1", frames_: Ros2Frames | None = None,
                 *, images: str = "raw", jpeg_quality: int = 90, n_sigma: float = 2.0,
                 min_ellipsoid_m: float = 0.05, max_ellipsoid_m: float = 50.0) -> None:
        if images not in IMAGE_MODES:
            raise ValueError(f"images must be one of {', '.join(IMAGE_MODES)}, got {images!r}")
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
        self.types = typestore.types
        self.vehicle = vehicle
        self.frames = frames_ or Ros2Frames()
        self.images = images
        self.jpeg_quality = int(jpeg_quality)
        self.n_sigma = float(n_sigma)
        self.ellipsoid_limits_m = (float(min_ellipsoid_m), float(max_ellipsoid_m))
        self.topics = {name: f"/{ros_name(vehicle)}/{name}" for name in (
            "odom", "camera/image_raw", "camera/image_raw/compressed", "camera/camera_info",
            "camera/preview/compressed", "cmd_vel", "assistive_force",
            "master/feedback_force", "feature_map", "feature_truth")}
        self.topics.update(tf="/tf", tf_static="/tf_static")
        self._static_sent = False
        self._calibration: pb.CameraCalibration | None = None
        self._handlers: dict[type, Callable[[Any], list[Ros2Message]]] = {
            pb.UavState: self._on_uav, pb.CameraImage: self._on_image,
            pb.CameraCalibration: self._on_calibration, pb.CameraJpeg: self._on_jpeg,
            pb.VelocityCommand: self._on_command, pb.AssistiveForce: self._on_force,
            pb.MasterState: self._on_master, pb.FeatureMap: self._on_map,
            pb.FeatureTruth: self._on_truth,
        }

    def converts(self, message_type: type) -> bool:
        """True if messages of this bus type give ROS 2 messages."""
        return message_type in self._handlers

    def on_message(self, msg: Any) -> list[Ros2Message]:
        """A decoded, valid bus message of this vehicle; [] for a type that is not exported."""
        handler = self._handlers.get(type(msg))
        return [] if handler is None else handler(msg)

    # ---- building blocks -----------------------------------------------------------------

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        t = self.types
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
            sec=sec, nanosec=nanosec), frame_id=frame_id)

    def _vector3(self, v) -> Any:
        return self.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]),
                                                        z=float(v[2]))

    def _point(self, p) -> Any:
        return self.types["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]),
                                                      z=float(p[2]))

    def _quaternion(self, q=(0.0, 0.0, 0.0, 1.0)) -> Any:
        return self.types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]),
                                                           z=float(q[2]), w=float(q[3]))

    def _pose(self, p, q=(0.0, 0.0, 0.0, 1.0)) -> Any:
        return self.types["geometry_msgs/msg/Pose"](position=self._point(p),
                                                     orientation=self._quaternion(q))

    def _color(self, rgba) -> Any:
        r, g, b, a = rgba
        return self.types["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a)

    def _transform(self, stamp_ns: int, parent: str, child: str, p, q) -> Any:
        t = self.types
        return t["geometry_msgs/msg/TransformStamped"](
            header=self._header(stamp_ns, parent), child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](translation=self._vector3(p),
                                                       rotation=self._quaternion(q)))

    def _wrench(self, stamp_ns: int, frame_id: str, force, torque=(0.0, 0.0, 0.0)) -> Any:
        t = self.types
        return t[WRENCH_STAMPED](header=self._header(stamp_ns, frame_id),
                                 wrench=t["geometry_msgs/msg/Wrench"](
                                     force=self._vector3(force), torque=self._vector3(torque)))

    def _marker(self, stamp_ns: int, ns: str, marker_id: int, marker_type: int, **kw) -> Any:
        t = self.types
        marker = t["visualization_msgs/msg/Marker"]
        fields = marker.__dataclass_fields__
        values = dict(
            header=self._header(stamp_ns, self.frames.map), ns=ns, id=int(marker_id),
            type=marker_type, action=marker.ADD, pose=self._pose((0.0, 0.0, 0.0)),
            scale=self._vector3((1.0, 1.0, 1.0)), color=self._color((1.0, 1.0, 1.0, 1.0)),
            lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            frame_locked=False, points=[], colors=[], text="", mesh_resource="",
            mesh_use_embedded_materials=False)
        if "texture" in fields:          # the texture and mesh-file fields of Humble and later
            values.update(texture_resource="", uv_coordinates=[],
                          texture=t[COMPRESSED_IMAGE](header=self._header(0, ""), format="",
                                                      data=np.empty(0, np.uint8)),
                          mesh_file=t["visualization_msgs/msg/MeshFile"](
                              filename="", data=np.empty(0, np.uint8)))
        values.update(kw)
        return marker(**values)

    # ---- handlers ------------------------------------------------------------------------

    def _on_uav(self, msg: pb.UavState) -> list[Ros2Message]:
        t, f = self.types, self.frames
        stamp = msg.header.stamp_ns
        p = messages.vector(msg.position_m)
        v = messages.vector(msg.velocity_mps)
        zeros = np.zeros(36)
        odom = t[ODOMETRY](
            header=self._header(stamp, f.map), child_frame_id=f.base_link,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=self._pose(p),
                                                           covariance=zeros),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=self._vector3(v),
                                                   angular=self._vector3((0.0, 0.0, 0.0))),
                covariance=zeros.copy()))
        out = []
        if not self._static_sent:
            self._static_sent = True
            out.append(Ros2Message(self.topics["tf_static"], TF_MESSAGE, t[TF_MESSAGE](
                transforms=[self._transform(stamp, f.base_link, f.camera, (0.0, 0.0, 0.0),
                                            CAMERA_IN_BASE)])))
        out.append(Ros2Message(self.topics["odom"], ODOMETRY, odom))
        out.append(Ros2Message(self.topics["tf"], TF_MESSAGE, t[TF_MESSAGE](
            transforms=[self._transform(stamp, f.map, f.base_link, p, (0.0, 0.0, 0.0, 1.0))])))
        return out

    def _on_calibration(self, msg: pb.CameraCalibration) -> list[Ros2Message]:
        self._calibration = msg
        return []

    def _camera_info(self, stamp_ns: int) -> Any:
        t = self.types
        cal = self._calibration.calibration
        k = np.asarray(cal.K, dtype=np.float64)       # R and P may be left out on the bus
        return t[CAMERA_INFO](
            header=self._header(stamp_ns, self.frames.camera), height=int(cal.height),
            width=int(cal.width), distortion_model=cal.distortion_model or "plumb_bob",
            d=np.asarray(cal.D, dtype=np.float64), k=k,
            r=np.asarray(cal.R, dtype=np.float64) if len(cal.R) == 9 else np.eye(3).ravel(),
            p=np.asarray(cal.P, dtype=np.float64) if len(cal.P) == 12
            else np.hstack([k.reshape(3, 3), np.zeros((3, 1))]).ravel(),
            binning_x=0, binning_y=0,
            roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                      width=0, do_rectify=False))

    def _on_image(self, msg: pb.CameraImage) -> list[Ros2Message]:
        t, im = self.types, msg.image
        stamp = msg.header.stamp_ns
        header = self._header(stamp, self.frames.camera)
        out = []
        jpeg_format = _JPEG_FORMATS.get(im.encoding)
        if self.images == "compressed" and jpeg_format is not None:
            pixels = messages.image_array(msg)
            if im.encoding in _TO_BGR:
                pixels = cv2.cvtColor(pixels, _TO_BGR[im.encoding])
            ok, data = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY,
                                                     self.jpeg_quality])
            if ok:
                out.append(Ros2Message(self.topics["camera/image_raw/compressed"],
                                       COMPRESSED_IMAGE, t[COMPRESSED_IMAGE](
                                           header=header, format=jpeg_format,
                                           data=data.ravel())))
        if not out:
            out.append(Ros2Message(self.topics["camera/image_raw"], IMAGE, t[IMAGE](
                header=header, height=int(im.height), width=int(im.width),
                encoding=im.encoding, is_bigendian=0, step=int(im.step),
                data=np.frombuffer(im.data, dtype=np.uint8))))
        if self._calibration is not None:
            out.append(Ros2Message(self.topics["camera/camera_info"], CAMERA_INFO,
                                   self._camera_info(stamp)))
        return out

    def _on_jpeg(self, msg: pb.CameraJpeg) -> list[Ros2Message]:
        return [Ros2Message(self.topics["camera/preview/compressed"], COMPRESSED_IMAGE,
                            self.types[COMPRESSED_IMAGE](
                                header=self._header(msg.header.stamp_ns, self.frames.camera),
                                format="jpeg",
                                data=np.frombuffer(msg.image.data, dtype=np.uint8)))]

    def _on_command(self, msg: pb.VelocityCommand) -> list[Ros2Message]:
        t = self.types
        v = messages.vector(msg.v_s_mps)
        return [Ros2Message(self.topics["cmd_vel"], TWIST_STAMPED, t[TWIST_STAMPED](
            header=self._header(msg.header.stamp_ns, self.frames.base_link),
            twist=t["geometry_msgs/msg/Twist"](linear=self._vector3((v[0], v[1], 0.0)),
                                               angular=self._vector3((0.0, 0.0, 0.0)))))]

    def _on_force(self, msg: pb.AssistiveForce) -> list[Ros2Message]:
        f = messages.vector(msg.f_a_n)
        return [Ros2Message(self.topics["assistive_force"], WRENCH_STAMPED, self._wrench(
            msg.header.stamp_ns, self.frames.base_link, (f[0], f[1], 0.0)))]

    def _on_master(self, msg: pb.MasterState) -> list[Ros2Message]:
        f_m = np.asarray(msg.f_m, dtype=np.float64)
        if f_m.size != 6:
            return []
        return [Ros2Message(self.topics["master/feedback_force"], WRENCH_STAMPED, self._wrench(
            msg.header.stamp_ns, self.frames.master, f_m[:3], f_m[3:]))]

    def _on_map(self, msg: pb.FeatureMap) -> list[Ros2Message]:
        t = self.types
        marker = t["visualization_msgs/msg/Marker"]
        stamp = msg.header.stamp_ns
        fmap = messages.feature_map_arrays(msg)
        quats, sizes = covariance_ellipsoids(fmap.covariances, self.n_sigma,
                                             *self.ellipsoid_limits_m)
        markers = [self._marker(stamp, "", 0, marker.SPHERE, action=marker.DELETEALL)]
        for i, p, q, d, on in zip(fmap.ids, fmap.positions, quats, sizes, fmap.tracked,
                                  strict=True):
            markers.append(self._marker(stamp, "features", i, marker.SPHERE,
                                        pose=self._pose(p, q), scale=self._vector3(d),
                                        color=self._color(TRACKED_COLOR if on else LOST_COLOR)))
            markers.append(self._marker(stamp, "feature_ids", i, marker.TEXT_VIEW_FACING,
                                        pose=self._pose(p + np.array([0.0, 0.0, 1.0])),
                                        scale=self._vector3((0.0, 0.0, 0.8)),
                                        color=self._color((1.0, 1.0, 1.0, 1.0)),
                                        text=str(int(i))))
        return [Ros2Message(self.topics["feature_map"], MARKER_ARRAY,
                            t[MARKER_ARRAY](markers=markers))]

    def _on_truth(self, msg: pb.FeatureTruth) -> list[Ros2Message]:
        t = self.types
        marker = t["visualization_msgs/msg/Marker"]
        _, positions = messages.feature_truth_arrays(msg)
        cubes = self._marker(msg.header.stamp_ns, "truth", 0, marker.CUBE_LIST,
                             scale=self._vector3((0.6, 0.6, 0.6)),
                             color=self._color(TRUTH_COLOR),
                             points=[self._point(p) for p in positions])
        return [Ros2Message(self.topics["feature_truth"], MARKER_ARRAY,
                            t[MARKER_ARRAY](markers=[cubes]))]
