"""The marker world's geometry and looks, shared by its two renderers (no renderer here).

Geometry
- Every feature i is a square pillar standing on the ground whose TOP face carries the ArUco
  marker with the feature's id (`DICT_4X4_250` by default, ids 0..249). The feature point is
  the centre of the marker, i.e. the centre of the top face, at the feature's world position
  (x, y, h), h in [0, 15.5] m. The marker is axis-aligned: its top row faces north.
- The marker (its black square, border bits included: 6 x 6 cells for a 4x4 dictionary) is
  `marker_side_m` = 3 m wide; a white quiet zone of `quiet_cells` = 1 cell (0.5 m) surrounds it,
  so the top face is 4 m wide. The pillar's sides are grey.
- The ground is a flat grey plane at z = `ground_z` = -5 cm, just below z = 0 so that a marker
  at height 0 stands above it.

Size of a marker in the image: side_px = f * marker_side_m / depth with depth = altitude - h.
From 32 m with a 90 degree HFOV:
    320 x 240 (f = 160 px): 15 px (2.5 px a cell) at h = 0 up to 29 px (4.8 px a cell) at 15.5 m;
    640 x 480 (f = 320 px): 30 px (5 px a cell) up to 58 px.
15 px (2.5 px a cell) is about the least ArUco decodes reliably: in a sweep of 100 frames over
the rendered 225-feature grid at each size, every marker fully in view and unhidden was found
(1064 of 1064 at 320 x 240, 1088 of 1089 at 640 x 480: one clean 52 px marker lost in OpenCV's
candidate grouping), with the settings of `vision.detector`. 3 m also keeps the top faces of
the jittered grid (10 m spacing, +-3 m jitter, so at least 4 m apart along an axis) from
overlapping; a taller pillar can still hide part of a lower neighbour's marker (`occluded`).
`world.feature_cluster` draws positions uniformly, so two of its features can fall closer than
4 m and their top faces then overlap (the higher one wins in the image).

The camera sits at the UAV position with the constant orientation of `frames` (x_C east,
y_C south, z_C down): image right is east and image down is south, the ideal pinhole of
`CameraConfig.intrinsics()` (pixel centres at integers, OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import cv2
import numpy as np

from activeteleop.protocol import frames
from activeteleop.services.uav_sim.camera import CameraConfig

#: Name of the default ArUco dictionary: 4x4 bits, 250 ids (225 features in the exploration).
DEFAULT_DICTIONARY = "DICT_4X4_250"
#: The camera's near plane (m): both renderers clip at it, so a pillar rising above the camera
#: is seen from there down.
NEAR_M = 0.5
#: TinyRenderer's ambient coefficient: a face lit edge-on shows 0.6 of its texture's colour.
AMBIENT = 0.6


@dataclass(frozen=True)
class MarkerStyle:
    """How the features look. marker_side_m: side of the marker's black square (border bits
    included), m. quiet_cells: white margin around it on the top face, in marker cells.
    texels_per_cell: texture resolution. ground_z: height of the ground plane, m. Colours are
    RGB in [0, 1]."""

    dictionary: str = DEFAULT_DICTIONARY
    marker_side_m: float = 3.0
    quiet_cells: int = 1
    texels_per_cell: int = 8
    ground_z: float = -0.05
    ground_rgb: tuple[float, float, float] = (0.35, 0.38, 0.33)
    side_rgb: tuple[float, float, float] = (0.55, 0.55, 0.55)

    @property
    def ground_rgb8(self) -> np.ndarray:
        """The ground as drawn under the light from above (3,) uint8: its rgb, truncated, as
        TinyRenderer shades a face that faces the light."""
        return np.floor(255.0 * np.asarray(self.ground_rgb)).astype(np.uint8)

    @property
    def side_rgb8(self) -> np.ndarray:
        """A pillar's side as drawn (3,) uint8: the ambient share of its texture's grey."""
        return np.floor(AMBIENT * np.round(255 * np.asarray(self.side_rgb))).astype(np.uint8)

    @property
    def marker_cells(self) -> int:
        """Cells across the marker's black square: the data bits plus one border bit a side."""
        return aruco_dictionary(self.dictionary).markerSize + 2

    @property
    def top_side_m(self) -> float:
        """Side of the pillar's top face (marker plus quiet zone), m."""
        cells = self.marker_cells
        return self.marker_side_m * (cells + 2 * self.quiet_cells) / cells


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined OpenCV ArUco dictionary called `name`, e.g. "DICT_4X4_250"."""
    try:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    except AttributeError:
        raise ValueError(f"unknown ArUco dictionary {name!r}") from None


def dictionary_size(name: str) -> int:
    return int(aruco_dictionary(name).bytesList.shape[0])


def project(
    config: CameraConfig, camera_position: np.ndarray, points_w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) (OpenCV, pixel centres at integers) of world points (N, 3) and
    their depths z_C (N,), by the pinhole of config.intrinsics()."""
    K, _ = config.intrinsics()
    p_c = frames.world_to_camera(np.atleast_2d(points_w) - np.asarray(camera_position))
    z = p_c[:, 2]
    uv = K[:2, :2] @ (p_c[:, :2] / z[:, None]).T + K[:2, 2:3]
    return uv.T, z


def marker_corners_world(features_w: np.ndarray, style: MarkerStyle) -> np.ndarray:
    """World corners (N, 4, 3) of each marker's black square, in ArUco's order (top-left,
    top-right, bottom-right, bottom-left of the marker image: NW, NE, SE, SW)."""
    half = 0.5 * style.marker_side_m
    offsets = np.array([[-half, half, 0.0], [half, half, 0.0], [half, -half, 0.0],
                        [-half, -half, 0.0]])
    return np.atleast_2d(features_w)[:, None, :] + offsets[None]


def top_corners(features_w: np.ndarray, style: MarkerStyle) -> np.ndarray:
    """World corners (N, 4, 3) of each pillar's top face (marker and quiet zone), NW NE SE SW."""
    return marker_corners_world(features_w, replace(style, marker_side_m=style.top_side_m))


def occluded(
    config: CameraConfig, camera_position: np.ndarray, features_w: np.ndarray,
    style: MarkerStyle | None = None, candidates: np.ndarray | None = None,
) -> np.ndarray:
    """Mask (N,) of features whose top face is at least partly hidden in the image by another
    pillar (only a pillar whose top is higher can hide it: the camera looks down). Checks the
    features of `candidates` (a mask, default all) against every pillar in front of the camera.
    """
    style = style or MarkerStyle()
    features_w = np.atleast_2d(np.asarray(features_w, dtype=float))
    n = len(features_w)
    candidates = np.ones(n, bool) if candidates is None else np.asarray(candidates, bool)
    tops = top_corners(features_w, style)
    bottoms = tops.copy()
    bottoms[:, :, 2] = style.ground_z
    cam = np.asarray(camera_position, dtype=float)
    uv_top, z_top = project(config, cam, tops.reshape(-1, 3))
    uv_bot, z_bot = project(config, cam, bottoms.reshape(-1, 3))
    uv_top, uv_bot = uv_top.reshape(n, 4, 2), uv_bot.reshape(n, 4, 2)
    in_front = (z_top.reshape(n, 4) > 0).all(1) & (z_bot.reshape(n, 4) > 0).all(1)
    out = np.zeros(n, bool)
    for i in np.flatnonzero(candidates & in_front):
        face = uv_top[i].astype(np.float32)
        lo, hi = face.min(0), face.max(0)
        for j in np.flatnonzero(in_front & (features_w[:, 2] > features_w[i, 2])):
            pts = np.concatenate([uv_top[j], uv_bot[j]])
            if (pts.max(0) < lo).any() or (pts.min(0) > hi).any():
                continue
            hull = cv2.convexHull(pts.astype(np.float32))
            area, _ = cv2.intersectConvexConvex(face, hull)
            if area > 1e-3:
                out[i] = True
                break
    return out


def expected_detectable(
    config: CameraConfig,
    camera_position: np.ndarray,
    features_w: np.ndarray,
    style: MarkerStyle | None = None,
    min_side_px: float = 14.0,
    margin_px: float = 3.0,
    exclude_occluded: bool = True,
) -> np.ndarray:
    """Mask (N,) of features whose whole top face (marker and quiet zone) lies inside the image
    with margin_px to spare, unhidden by other pillars (when exclude_occluded), and whose marker
    is at least min_side_px wide."""
    style = style or MarkerStyle()
    features_w = np.atleast_2d(np.asarray(features_w, dtype=float))
    n = len(features_w)
    uv, z = project(config, camera_position, top_corners(features_w, style).reshape(-1, 3))
    uv, z = uv.reshape(n, 4, 2), z.reshape(n, 4)
    out = (z > 0).all(1) & (uv >= margin_px).all((1, 2))
    out &= (uv[:, :, 0] <= config.width - 1 - margin_px).all(1)
    out &= (uv[:, :, 1] <= config.height - 1 - margin_px).all(1)
    _, zc = project(config, camera_position, features_w)
    side_px = config.focal_px * style.marker_side_m / np.where(zc > 0, zc, np.inf)
    out &= side_px >= min_side_px
    if exclude_occluded:
        out &= ~occluded(config, camera_position, features_w, style, candidates=out)
    return out



# --- textures

def texture_layout(style: MarkerStyle) -> tuple[int, int]:
    """(side, band) in texels: the top face's square and the grey band below it for the sides."""
    side = (style.marker_cells + 2 * style.quiet_cells) * style.texels_per_cell
    return side, style.texels_per_cell


def marker_texture(marker_id: int, style: MarkerStyle) -> np.ndarray:
    """RGB texture (side + band, side, 3) uint8: the marker with its white quiet zone on top,
    then a grey band that the pillar's sides sample."""
    side, band = texture_layout(style)
    tpc = style.texels_per_cell
    marker = cv2.aruco.generateImageMarker(
        aruco_dictionary(style.dictionary), int(marker_id), style.marker_cells * tpc
    )
    q = style.quiet_cells * tpc
    top = np.full((side, side), 255, np.uint8)
    top[q : q + marker.shape[0], q : q + marker.shape[1]] = marker
    grey = np.round(255 * np.asarray(style.side_rgb)).astype(np.uint8)
    tex = np.empty((side + band, side, 3), np.uint8)
    tex[:side] = top[:, :, None]
    tex[side:] = grey
    return tex


def check_features(features_w: np.ndarray, ids: np.ndarray | None, style: MarkerStyle
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The features (N, 3) and marker ids (N,) of a world (ids default 0..N-1), as float and
    int64 copies; ValueError unless the ids are unique and within the dictionary and every
    feature stands above the ground."""
    features_w = np.atleast_2d(np.asarray(features_w, dtype=float)).copy()
    n = len(features_w)
    ids = np.arange(n) if ids is None else np.asarray(ids, dtype=np.int64).ravel().copy()
    if features_w.shape != (n, 3) or ids.shape != (n,):
        raise ValueError("features_w must be (N, 3) and ids (N,)")
    size = dictionary_size(style.dictionary)
    if n and (ids.min() < 0 or ids.max() >= size):
        raise ValueError(f"marker ids must lie in [0, {size}) for {style.dictionary}")
    if len(np.unique(ids)) != n:
        raise ValueError("marker ids must be unique")
    if n and (features_w[:, 2] <= style.ground_z).any():
        raise ValueError("feature heights must lie above the ground plane")
    return features_w, ids


#: The marker world's renderers: the exact ray caster (raycast_render.py, the default) and
#: pybullet's TinyRenderer (render.py, the reference it is tested against).
RENDERERS = ("raycast", "pybullet")


class RenderedWorld(Protocol):
    """What either renderer's world offers (RaycastWorld, MarkerWorld)."""

    features_w: np.ndarray
    ids: np.ndarray

    def render(self, camera_position: np.ndarray, config: CameraConfig | None = None,
               gray: bool = False) -> np.ndarray: ...

    def close(self) -> None: ...

    def __enter__(self) -> RenderedWorld: ...

    def __exit__(self, *exc: object) -> None: ...


def open_world(renderer: str, features_w: np.ndarray, ids: np.ndarray | None = None,
               style: MarkerStyle | None = None) -> RenderedWorld:
    """The marker world of `renderer` (one of RENDERERS) over these features; its `render`
    and `close` are those of either class. pybullet is imported only when asked for."""
    if renderer == "raycast":
        from activeteleop.services.uav_sim.raycast_render import RaycastWorld
        return RaycastWorld(features_w, ids, style)
    if renderer == "pybullet":
        from activeteleop.services.uav_sim.render import MarkerWorld
        return MarkerWorld(features_w, ids, style)
    raise ValueError(f"renderer must be one of {', '.join(RENDERERS)}, got {renderer!r}")
