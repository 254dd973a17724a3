"""ArUco detection and marker bearings from calibrated intrinsics (pure, no I/O).

For each marker found by OpenCV's `ArucoDetector` the four corners are undistorted with
`cv2.undistortPoints(K, distortion)` into normalised image coordinates, the marker's centre is
the intersection of its diagonals there (the image of a square's centre under any projective
map, so it stays exact when the marker is seen obliquely, unlike the mean of the corners), and
its bearing is the unit vector normalise((x, y, 1)) in the camera frame of `frames` (x east,
y south, z down for the downward camera). The marker id is the feature id. The image's own
stamp is passed through untouched.

An id seen more than once in one image is ambiguous (a world has one marker per id) and all its
detections are dropped; `Detections.duplicates` counts them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from activeteleop.services.uav_sim.camera import CameraConfig

DEFAULT_DICTIONARY = "DICT_4X4_250"

_REFINEMENT = {
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
}


@dataclass(frozen=True)
class DetectorConfig:
    """dictionary: OpenCV predefined ArUco dictionary name. corner_refinement: "none",
    "subpix" or "contour". min_perimeter_rate: the smallest marker perimeter accepted, as a
    fraction of the image's larger side (OpenCV's minMarkerPerimeterRate).
    min_marker_distance_rate: OpenCV's minMarkerDistanceRate. Its default 0.125 loses markers
    whose white quiet zone is one cell wide on a darker ground: the zone's outline is a second
    square candidate one cell outside the marker, the two count as "too close" and the detector
    sometimes keeps the outline (which does not decode) and drops the marker (about 5 % of the
    unhidden markers of the rendered grid). 0.05 keeps both; 0.01 starts to report one marker
    twice."""

    dictionary: str = DEFAULT_DICTIONARY
    corner_refinement: str = "subpix"
    subpix_window_px: int = 2
    min_perimeter_rate: float = 0.03
    min_marker_distance_rate: float = 0.05

    def parameters(self) -> cv2.aruco.DetectorParameters:
        if self.corner_refinement not in _REFINEMENT:
            raise ValueError(f"corner_refinement must be one of {sorted(_REFINEMENT)}")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = _REFINEMENT[self.corner_refinement]
        params.cornerRefinementWinSize = self.subpix_window_px
        params.minMarkerPerimeterRate = self.min_perimeter_rate
        params.minMarkerDistanceRate = self.min_marker_distance_rate
        return params


@dataclass(frozen=True)
class Detections:
    """The markers of one image. ids (M,) int64 sorted ascending; bearings (M, 3) unit vectors
    in the camera frame; centres_px (M, 2) the undistorted pixel of each marker centre;
    corners_px (M, 4, 2) the detected (distorted) corners in ArUco order."""

    stamp_ns: int
    ids: np.ndarray
    bearings: np.ndarray
    centres_px: np.ndarray
    corners_px: np.ndarray
    duplicates: int = 0

    @classmethod
    def empty(cls, stamp_ns: int) -> Detections:
        return cls(stamp_ns, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 2)),
                   np.zeros((0, 4, 2)))

    def __len__(self) -> int:
        return int(self.ids.size)


def diagonal_intersection(corners: np.ndarray) -> np.ndarray:
    """Intersection (M, 2) of the diagonals (c0, c2) and (c1, c3) of quadrilaterals (M, 4, 2);
    the mean of the corners where the diagonals are (nearly) parallel."""
    corners = np.asarray(corners, dtype=float)
    h = np.concatenate([corners, np.ones(corners.shape[:-1] + (1,))], axis=-1)
    point = np.cross(np.cross(h[:, 0], h[:, 2]), np.cross(h[:, 1], h[:, 3]))
    mean = corners.mean(axis=1)
    scale = np.abs(point[:, 2])
    ok = scale > 1e-12 * np.maximum(np.abs(point[:, :2]).max(axis=1), 1.0)
    out = mean.copy()
    out[ok] = point[ok, :2] / point[ok, 2:3]
    return out


def normalised_to_bearings(xy: np.ndarray) -> np.ndarray:
    """Unit bearings (M, 3) of normalised image points (M, 2): normalise((x, y, 1))."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    s = np.column_stack([xy, np.ones(len(xy))])
    return s / np.linalg.norm(s, axis=1, keepdims=True)


def undistort_normalised(points_px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised image coordinates (..., 2) of pixels (..., 2) under calibration (K, dist)."""
    pts = np.asarray(points_px, dtype=np.float64)
    if pts.size == 0:
        return np.zeros(pts.shape)
    out = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, dist)
    return out.reshape(pts.shape)


def pixels_to_bearings(points_px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Unit camera-frame bearings (M, 3) of pixels (M, 2)."""
    return normalised_to_bearings(undistort_normalised(points_px, K, dist))


class MarkerDetector:
    """ArUco markers -> (ids, bearings) for one calibrated camera (K (3, 3), distortion)."""

    def __init__(
        self,
        K: np.ndarray,
        dist: np.ndarray | None = None,
        config: DetectorConfig | None = None,
    ) -> None:
        self.config = config or DetectorConfig()
        self.K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).ravel()
        name = self.config.dictionary
        try:
            dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        except AttributeError:
            raise ValueError(f"unknown ArUco dictionary {name!r}") from None
        self._detector = cv2.aruco.ArucoDetector(dictionary, self.config.parameters())

    @classmethod
    def for_camera(cls, camera: CameraConfig, config: DetectorConfig | None = None
                   ) -> MarkerDetector:
        K, dist = camera.intrinsics()
        return cls(K, dist, config)

    def detect(self, image: np.ndarray, stamp_ns: int = 0) -> Detections:
        """Markers in an (H, W) gray or (H, W, 3) RGB uint8 image, stamped with stamp_ns."""
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError("image must be an (H, W) or (H, W, 3) uint8 array")
        if image.ndim == 3:
            if image.shape[2] != 3:
                raise ValueError("a colour image must have 3 channels")
            image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self._detector.detectMarkers(image)
        if ids is None or len(ids) == 0:
            return Detections.empty(stamp_ns)
        ids = np.asarray(ids, dtype=np.int64).ravel()
        corners_px = np.stack([np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners])
        unique, counts = np.unique(ids, return_counts=True)
        keep = np.isin(ids, unique[counts == 1])
        duplicates = int((~keep).sum())
        ids, corners_px = ids[keep], corners_px[keep]
        order = np.argsort(ids, kind="stable")
        ids, corners_px = ids[order], corners_px[order]
        centres_n = diagonal_intersection(undistort_normalised(corners_px, self.K, self.dist))
        bearings = normalised_to_bearings(centres_n)
        centres_px = centres_n @ self.K[:2, :2].T + self.K[:2, 2]
        return Detections(stamp_ns, ids, bearings, centres_px, corners_px, duplicates)


@dataclass
class VisionStats:
    frames: int = 0
    markers: int = 0
    duplicates: int = 0
    rejected_images: int = 0


@dataclass
class VisionNode:
    """The vision service's logic: one image in, its detections out (same stamp). Images whose
    size differs from the calibrated camera's are rejected (ValueError) and counted."""

    camera: CameraConfig
    config: DetectorConfig = field(default_factory=DetectorConfig)
    stats: VisionStats = field(default_factory=VisionStats)

    def __post_init__(self) -> None:
        self.detector = MarkerDetector.for_camera(self.camera, self.config)

    def on_image(self, stamp_ns: int, image: np.ndarray) -> Detections:
        shape = getattr(image, "shape", ())
        if tuple(shape[:2]) != (self.camera.height, self.camera.width):
            self.stats.rejected_images += 1
            raise ValueError(
                f"image of shape {shape} does not match the calibrated "
                f"{self.camera.width}x{self.camera.height} camera"
            )
        try:
            det = self.detector.detect(image, stamp_ns)
        except ValueError:
            self.stats.rejected_images += 1
            raise
        self.stats.frames += 1
        self.stats.markers += len(det)
        self.stats.duplicates += det.duplicates
        return det
