"""The marker world (marker_scene.py) rendered by pybullet's TinyRenderer: the reference.

The stack renders with the ray caster of raycast_render.py, which gives the same frames 8 to 15
times faster (tests/test_raycast_render.py compares them pixel by pixel); this renderer is the
reference that tests/test_render_vision.py pins to the pinhole, and `renderer = "pybullet"`.

The ground is a flat grey plane at z = `ground_z`. Under the light straight from above that
every render uses, a flat uniform plane renders as one flat colour, and TinyRenderer spends
much of a frame shading it pixel by pixel (with one pillar in view: 12 ms of which 1.5 ms
without the plane at 320 x 240; 50 ms and 6 ms at 640 x 480). So by default
(`ground_mesh=False`) the plane is composited instead: the pixels that no pillar covers (depth
buffer = 1) get the plane's rendered colour. The image is identical to the one with the plane
as a pybullet body (`ground_mesh=True`, kept and tested) and about twice as fast with the
225-feature grid in view (the pillars' own faces then cost the rest).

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
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from activeteleop.protocol import frames
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.services.uav_sim.marker_scene import (
    NEAR_M,
    MarkerStyle,
    check_features,
    marker_texture,
    texture_layout,
)

_GROUND_HALF_SIZE_M = 1000.0
_GROUND_THICKNESS_M = 0.02
_FAR_MARGIN_M = 50.0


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
    config: CameraConfig, near: float = NEAR_M, far: float = 100.0, client: int | None = None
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


def pillar_obj(style: MarkerStyle) -> str:
    """Wavefront OBJ of the unit pillar: top face z = 0 over [-0.5, 0.5]^2 with UVs on the
    marker part of the texture (its first image row on the north edge), sides down to z = -1
    mapped to the grey band; no bottom face. Scaled per feature by (top side, top side, height).
    """
    side, band = texture_layout(style)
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
        self._ground_rgb = self.style.ground_rgb8
        self.features_w, self.ids = check_features(features_w, ids, self.style)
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
            projectionMatrix=projection_matrix(config, NEAR_M, far, self.client),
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
