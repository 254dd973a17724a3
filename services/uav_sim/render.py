"""The rendered world: features as ArUco-marked pillars seen by the downward camera (pybullet).

Geometry
- Every feature i is a square pillar standing on the ground whose TOP face carries the ArUco
  marker with the feature's id (`DICT_4X4_250` by default, ids 0..249). The feature point is
  the centre of the marker, i.e. the centre of the top face, at the feature's world position
  (x, y, h), h in [0, 15.5] m. The marker is axis-aligned: its top row faces north.
- The marker (its black square, border bits included: 6 x 6 cells for a 4x4 dictionary) is
  `marker_side_m` = 3 m wide; a white quiet zone of `quiet_cells` = 1 cell (0.5 m) surrounds it,
  so the top face is 4 m wide. The pillar's sides are grey.
- The ground is a flat grey plane at z = `ground_z` = -5 cm, just below z = 0 so that a marker
  at height 0 does not fight with it in the depth buffer. Under the light straight from above
  that every render uses, a flat uniform plane renders as one flat colour, and TinyRenderer
  spends much of a frame shading it pixel by pixel (with one pillar in view: 12 ms of which
  1.5 ms without the plane at 320 x 240; 50 ms and 6 ms at 640 x 480). So by default
  (`ground_mesh=False`) the plane is composited instead: the pixels that no pillar covers
  (depth buffer = 1) get the plane's rendered colour. The image is identical to the one with
  the plane as a pybullet body (`ground_mesh=True`, kept and tested) and about twice as fast
  with the 225-feature grid in view (the pillars' own faces then cost the rest).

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

Projection
The camera sits at the UAV position with the constant orientation of `frames` (x_C east,
y_C south, z_C down): pybullet looks from the eye straight down with "up" = north, so image
right is east and image down is south. The image is the ideal pinhole of
`CameraConfig.intrinsics()`: pixel (u, v) (pixel centres at integers, OpenCV) of a point with
camera coordinates (x, y, z) is u = cx + f x / z, v = cy + f y / z, cx = (W - 1) / 2,
cy = (H - 1) / 2. `computeProjectionMatrixFOV` takes the VERTICAL field of view
2 atan(H / 2f) and aspect W / H; pybullet's TinyRenderer samples pixel column i at the
continuous image coordinate i and row j at j + 1 (it rasterises at integer positions, bottom-up,
then flips the rows), so the projection matrix gets a principal-point shift of (+1/W, +1/H) in
normalised device coordinates that moves those samples onto the pixel centres of the pinhole
above (`projection_matrix`). The render tests check this to a fraction of a pixel.

Each `MarkerWorld` owns its own `p.DIRECT` client and passes its physicsClientId to every
call, so several worlds coexist in one process. The marker textures (PNG) and the unit pillar
mesh (OBJ with explicit UVs; a textured GEOM_BOX shows only part of a texture) are generated
once into a cache directory.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from activeteleop.protocol import frames
from activeteleop.services.uav_sim.camera import CameraConfig

#: Name of the default ArUco dictionary: 4x4 bits, 250 ids (225 features in the exploration).
DEFAULT_DICTIONARY = "DICT_4X4_250"
_GROUND_HALF_SIZE_M = 1000.0
_GROUND_THICKNESS_M = 0.02
_NEAR_M = 0.5
_FAR_MARGIN_M = 50.0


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


# --- camera matrices -------------------------------------------------------------------------


def vertical_fov_deg(config: CameraConfig) -> float:
    """Vertical field of view (degrees) of the square-pixel pinhole of `config`."""
    return float(np.degrees(2.0 * np.arctan(0.5 * config.height / config.focal_px)))


def view_matrix(camera_position: np.ndarray, client: int | None = None) -> tuple[float, ...]:
    """pybullet view matrix of the downward camera at camera_position (world, m): it looks
    along -z_W with north as image up, so image right = east = x_C, image down = south = y_C."""
    eye = np.asarray(camera_position, dtype=float)
    kwargs = {} if client is None else {"physicsClientId": client}
    return p.computeViewMatrix(
        eye.tolist(), (eye + frames.R_WORLD_FROM_CAMERA[:, 2]).tolist(),
        (-frames.R_WORLD_FROM_CAMERA[:, 1]).tolist(), **kwargs,
    )


def projection_matrix(
    config: CameraConfig, near: float = _NEAR_M, far: float = 100.0, client: int | None = None
) -> tuple[float, ...]:
    """pybullet (OpenGL, column-major) projection matrix whose TinyRenderer image is the pinhole
    of config.intrinsics(): computeProjectionMatrixFOV(vertical fov, W/H) plus the half-pixel
    principal-point shift described in the module docstring."""
    kwargs = {} if client is None else {"physicsClientId": client}
    proj = list(p.computeProjectionMatrixFOV(
        vertical_fov_deg(config), config.width / config.height, near, far, **kwargs
    ))
    # Column-major: element (row 0, col 2) is index 8, (row 1, col 2) is index 9. With
    # x_ndc = P00 x_e / -z_e - P02, a shift of +1/W moves the image by half a pixel left.
    proj[8] += 1.0 / config.width
    proj[9] += 1.0 / config.height
    return tuple(proj)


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


def _top_corners(features_w: np.ndarray, style: MarkerStyle) -> np.ndarray:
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
    tops = _top_corners(features_w, style)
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
    uv, z = project(config, camera_position, _top_corners(features_w, style).reshape(-1, 3))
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


# --- generated assets -----------------------------------------------------------------------


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _texture_layout(style: MarkerStyle) -> tuple[int, int]:
    """(side, band) in texels: the top face's square and the grey band below it for the sides."""
    side = (style.marker_cells + 2 * style.quiet_cells) * style.texels_per_cell
    return side, style.texels_per_cell


def marker_texture(marker_id: int, style: MarkerStyle) -> np.ndarray:
    """RGB texture (side + band, side, 3) uint8: the marker with its white quiet zone on top,
    then a grey band that the pillar's sides sample."""
    side, band = _texture_layout(style)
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


def pillar_obj(style: MarkerStyle) -> str:
    """Wavefront OBJ of the unit pillar: top face z = 0 over [-0.5, 0.5]^2 with UVs on the
    marker part of the texture (its first image row on the north edge), sides down to z = -1
    mapped to the grey band; no bottom face. Scaled per feature by (top side, top side, height).
    """
    side, band = _texture_layout(style)
    v0 = band / (side + band)  # OBJ v = 0 is the image's last row: the band is at the bottom
    vg = 0.5 * v0
    lines = ["# unit pillar: textured top (marker), grey sides"]
    top = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]  # SW, SE, NE, NW
    for x, y in top:
        lines.append(f"v {x} {y} 0")
    for x, y in top:
        lines.append(f"v {x} {y} -1")
    lines += [f"vt 0 {v0}", f"vt 1 {v0}", "vt 1 1", "vt 0 1", f"vt 0.5 {vg}"]
    lines += ["vn 0 0 1", "vn 0 -1 0", "vn 1 0 0", "vn 0 1 0", "vn -1 0 0"]
    lines += ["f 1/1/1 2/2/1 3/3/1", "f 1/1/1 3/3/1 4/4/1"]
    # side k joins top edge (k, k+1) with the bottom ring, counter-clockwise seen from outside
    for k in range(4):
        a, b = k + 1, (k + 1) % 4 + 1
        n = k + 2
        lines.append(f"f {a + 4}/5/{n} {b + 4}/5/{n} {b}/5/{n}")
        lines.append(f"f {a + 4}/5/{n} {b}/5/{n} {a}/5/{n}")
    return "\n".join(lines) + "\n"


def default_cache_dir() -> Path:
    return Path(tempfile.gettempdir()) / "activeteleop-render"


class AssetCache:
    """Generated marker textures and the pillar mesh of one style, in a directory keyed by the
    style (safe to share between processes: files are written atomically)."""

    def __init__(self, style: MarkerStyle, root: Path | str | None = None) -> None:
        key = hashlib.sha1(repr((style.dictionary, style.marker_cells, style.quiet_cells,
                                 style.texels_per_cell, style.side_rgb)).encode()).hexdigest()
        self.style = style
        self.dir = Path(root or default_cache_dir()) / key[:12]
        self.dir.mkdir(parents=True, exist_ok=True)

    def mesh(self) -> Path:
        path = self.dir / "pillar.obj"
        if not path.exists():
            _atomic_write(path, pillar_obj(self.style).encode())
        return path

    def texture(self, marker_id: int) -> Path:
        path = self.dir / f"marker_{int(marker_id):04d}.png"
        if not path.exists():
            ok, png = cv2.imencode(".png", marker_texture(marker_id, self.style)[:, :, ::-1])
            if not ok:
                raise RuntimeError("cannot encode a marker texture")
            _atomic_write(path, png.tobytes())
        return path


# --- the world ------------------------------------------------------------------------------


class MarkerWorld:
    """A pybullet world (its own p.DIRECT client) of ArUco-marked pillars over a ground plane,
    rendered by the downward camera with ER_TINY_RENDERER.

    features_w: (N, 3) feature points (marker centres, world ENU, m), heights >= ground_z.
    ids: (N,) marker ids (default 0..N-1), unique and within the dictionary.
    """

    def __init__(
        self,
        features_w: np.ndarray,
        ids: np.ndarray | None = None,
        style: MarkerStyle | None = None,
        cache_dir: Path | str | None = None,
        ground_mesh: bool = False,
    ) -> None:
        self.style = style or MarkerStyle()
        self.ground_mesh = ground_mesh
        # TinyRenderer's colour of the plane under the light from above: its rgb, truncated
        self._ground_rgb = np.floor(255.0 * np.asarray(self.style.ground_rgb)).astype(np.uint8)
        self.features_w = np.atleast_2d(np.asarray(features_w, dtype=float)).copy()
        n = len(self.features_w)
        self.ids = np.arange(n) if ids is None else np.asarray(ids, dtype=np.int64).ravel()
        if self.features_w.shape != (n, 3) or self.ids.shape != (n,):
            raise ValueError("features_w must be (N, 3) and ids (N,)")
        size = dictionary_size(self.style.dictionary)
        if n and (self.ids.min() < 0 or self.ids.max() >= size):
            raise ValueError(f"marker ids must lie in [0, {size}) for {self.style.dictionary}")
        if len(np.unique(self.ids)) != n:
            raise ValueError("marker ids must be unique")
        if n and (self.features_w[:, 2] <= self.style.ground_z).any():
            raise ValueError("feature heights must lie above the ground plane")
        self.assets = AssetCache(self.style, cache_dir)
        self.client = p.connect(p.DIRECT)
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        c, st = self.client, self.style
        if self.ground_mesh:
            ground = p.createVisualShape(
                p.GEOM_BOX,
                halfExtents=[_GROUND_HALF_SIZE_M, _GROUND_HALF_SIZE_M, 0.5 * _GROUND_THICKNESS_M],
                rgbaColor=[*st.ground_rgb, 1.0], physicsClientId=c,
            )
            p.createMultiBody(
                baseVisualShapeIndex=ground,
                basePosition=[0.0, 0.0, st.ground_z - 0.5 * _GROUND_THICKNESS_M],
                physicsClientId=c,
            )
        mesh = str(self.assets.mesh())
        self.bodies: list[int] = []
        for fid, (x, y, h) in zip(self.ids, self.features_w, strict=True):
            shape = p.createVisualShape(
                p.GEOM_MESH, fileName=mesh,
                meshScale=[st.top_side_m, st.top_side_m, h - st.ground_z], physicsClientId=c,
            )
            body = p.createMultiBody(
                baseVisualShapeIndex=shape, basePosition=[x, y, h], physicsClientId=c
            )
            tex = p.loadTexture(str(self.assets.texture(fid)), physicsClientId=c)
            p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                                physicsClientId=c)
            self.bodies.append(body)

    def render(
        self, camera_position: np.ndarray, config: CameraConfig | None = None, gray: bool = False
    ) -> np.ndarray:
        """The camera image at camera_position (world, m): (H, W, 3) RGB uint8, or (H, W) uint8
        when gray. Row 0 is the northern edge, column 0 the western edge."""
        config = config or CameraConfig(width=320, height=240)
        if self.client < 0:
            raise RuntimeError("the world is closed")
        eye = np.asarray(camera_position, dtype=float)
        far = max(eye[2] - self.style.ground_z, 1.0) + _FAR_MARGIN_M
        _, _, rgba, depth, _ = p.getCameraImage(
            config.width, config.height,
            viewMatrix=view_matrix(eye, self.client),
            projectionMatrix=projection_matrix(config, _NEAR_M, far, self.client),
            renderer=p.ER_TINY_RENDERER, shadow=0, lightDirection=[0.0, 0.0, 1.0],
            flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(config.height, config.width, 4)[:, :, :3]
        if not self.ground_mesh:
            rgb = rgb.copy()
            rgb[np.asarray(depth).reshape(config.height, config.width) >= 1.0] = self._ground_rgb
        if gray:
            return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        return np.ascontiguousarray(rgb)

    def close(self) -> None:
        if getattr(self, "client", -1) >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> MarkerWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()
