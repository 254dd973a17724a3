"""The marker world rendered by casting each pixel's ray at the pillars (numpy, no GPU).

The same world and image as render.MarkerWorld (pybullet's TinyRenderer), found exactly and
ten times faster for this scene (1.5 ms a 320 x 240 frame against 14, 3.2 ms at 640 x 480
against 45, over the 225-feature grid; `activeteleop bench vision`): the camera is level and
looks straight down, and every object is an axis-aligned box (a pillar) over a flat ground.
Then the ray through pixel (u, v) is, at depth d (= z_C),

    p(d) = c + d (a, -b, -1),   a = (u - cx) / f,   b = (v - cy) / f,

so its east coordinate depends only on the pixel's column and its north coordinate only on its
row: the depths at which it is inside pillar j's footprint are two intervals, one per column
(x-slab) and one per row (y-slab), and the interval of the pillar's heights. The ray enters the
pillar at d_in = max of the three lower ends if that is below the least upper end. It enters
through the top face when the height interval binds (the marker, whose texel is again one
index per column and one per row: a gather), otherwise through the side of the binding slab.
Depth grows as height falls along every ray, so the surface a pixel sees is the one hit
highest: each pillar in view is cast only over its own bounding box in the image, and kept
where its hit is higher than what the pixel has so far (a height buffer starting at the
ground). No painter's order is needed, and a taller pillar hides its lower neighbours exactly.
The frame is drawn in one channel of colour indices (the scene has four colours) and coloured
by a look-up table at the end. A pillar that rises above the camera is seen from the near
plane (0.5 m) down, as pybullet clips it.

Shading is TinyRenderer's under the light straight from above that MarkerWorld uses: a face
facing the light shows its colour (the texture, the ground's rgb truncated), a side only the
ambient 0.6 of its grey (measured: 84 of the 140 of the texture). Texels are sampled nearest,
as TinyRenderer does, at the pixel centre (one sample, no anti-aliasing). tests/ compare the
two renderers pixel by pixel and by what ArUco detects in them.
"""

from __future__ import annotations

import cv2
import numpy as np

from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.services.uav_sim.marker_scene import (
    MarkerStyle,
    check_features,
    marker_texture,
)

#: TinyRenderer's ambient coefficient: a face lit edge-on shows 0.6 of its texture's colour.
AMBIENT = 0.6
_NEAR_M = 0.5


def _slabs(lo: np.ndarray, hi: np.ndarray, origin: float, slope: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Depths (P, K) between which origin + slope d lies in [lo, hi], for each pillar's
    interval (lo, hi (P,)) and pixel ray (slope (K,)). A ray along the slab (slope 0) gets a
    slope of 1e-300 instead: its interval is then all depths or none, as it should be."""
    slope = np.where(slope == 0.0, 1e-300, slope)
    with np.errstate(over="ignore"):
        t0 = (lo[:, None] - origin) / slope[None, :]
        t1 = (hi[:, None] - origin) / slope[None, :]
    return np.minimum(t0, t1), np.maximum(t0, t1)


class RaycastWorld:
    """ArUco-marked pillars over a ground plane, seen by the level downward camera (module doc).

    features_w: (N, 3) feature points (marker centres, world ENU, m), heights above ground_z.
    ids: (N,) marker ids (default 0..N-1), unique and within the dictionary.
    """

    def __init__(self, features_w: np.ndarray, ids: np.ndarray | None = None,
                 style: MarkerStyle | None = None) -> None:
        self.style = style or MarkerStyle()
        self.features_w, self.ids = check_features(features_w, ids, self.style)
        st = self.style
        ground = np.floor(255.0 * np.asarray(st.ground_rgb)).astype(np.uint8)
        side = np.floor(AMBIENT * np.round(255 * np.asarray(st.side_rgb))).astype(np.uint8)
        textures = [marker_texture(i, st) for i in self.ids]
        self._tex_side = int(textures[0].shape[1]) if textures else 0
        tops = np.stack([t[: self._tex_side] for t in textures]) if textures else np.zeros(
            (0, 0, 0, 3), np.uint8)
        # every colour of the image, and the tops as indices into it: the frame is drawn in
        # one channel of indices and coloured at the end by a look-up table
        colours, inverse = np.unique(np.concatenate([ground[None], side[None],
                                                     tops.reshape(-1, 3)]), axis=0,
                                     return_inverse=True)
        if len(colours) > 256:
            raise ValueError("the markers' textures have more than 256 colours")
        self._ground, self._side = np.uint8(inverse[0]), np.uint8(inverse[1])
        self._tops = inverse[2:].astype(np.uint8).reshape(tops.shape[:3])
        lut = np.zeros((256, 3), np.uint8)
        lut[: len(colours)] = colours
        self._lut_rgb = lut[None]
        self._lut_gray = cv2.cvtColor(lut[None], cv2.COLOR_RGB2GRAY)[0]
        self._top_side_m = st.top_side_m
        half = 0.5 * self._top_side_m
        self._x0, self._x1 = self.features_w[:, 0] - half, self.features_w[:, 0] + half
        self._y0, self._y1 = self.features_w[:, 1] - half, self.features_w[:, 1] + half
        self._top = self.features_w[:, 2]

    def _in_view(self, cam: np.ndarray, config: CameraConfig) -> list[tuple[int, ...]]:
        """(pillar, first and past-last column, first and past-last row) of each pillar whose
        image box meets the image: the box of its projected top and bottom corners."""
        f, cx, cy = config.focal_px, 0.5 * (config.width - 1), 0.5 * (config.height - 1)
        floor = np.full_like(self._top, cam[2] - self.style.ground_z)
        # a pillar rising above the camera is seen from the near plane down (as by pybullet)
        depth = np.stack([np.maximum(cam[2] - self._top, _NEAR_M), floor])
        ok = floor > _NEAR_M
        u0 = cx + f * (self._x0 - cam[0]) / depth
        u1 = cx + f * (self._x1 - cam[0]) / depth
        v0 = cy - f * (self._y1 - cam[1]) / depth
        v1 = cy - f * (self._y0 - cam[1]) / depth
        c0 = np.maximum(np.ceil(np.minimum(u0[0], u0[1])), 0).astype(int)
        c1 = np.minimum(np.floor(np.maximum(u1[0], u1[1])), config.width - 1).astype(int) + 1
        r0 = np.maximum(np.ceil(np.minimum(v0[0], v0[1])), 0).astype(int)
        r1 = np.minimum(np.floor(np.maximum(v1[0], v1[1])), config.height - 1).astype(int) + 1
        keep = np.flatnonzero(ok & (c0 < c1) & (r0 < r1))
        return list(zip(keep.tolist(), c0[keep].tolist(), c1[keep].tolist(),
                        r0[keep].tolist(), r1[keep].tolist(), strict=True))

    def render(self, camera_position: np.ndarray, config: CameraConfig | None = None,
               gray: bool = False) -> np.ndarray:
        """The camera image at camera_position (world, m): (H, W, 3) RGB uint8, or (H, W) uint8
        when gray. Row 0 is the northern edge, column 0 the western edge."""
        config = config or CameraConfig(width=320, height=240)
        cam = np.asarray(camera_position, dtype=float)
        H, W = config.height, config.width
        labels = np.full((H, W), self._ground, np.uint8)
        height = np.full((H, W), self.style.ground_z)
        view = self._in_view(cam, config)
        if view:
            self._cast(cam, config, view, labels, height)
        if gray:
            return cv2.LUT(labels, self._lut_gray)
        return cv2.LUT(cv2.merge((labels, labels, labels)), self._lut_rgb)

    def _cast(self, cam: np.ndarray, config: CameraConfig, view: list[tuple[int, ...]],
              labels: np.ndarray, height: np.ndarray) -> None:
        """Draw the pillars of `view` into labels (colour indices) by the height buffer."""
        H, W = config.height, config.width
        f, cx, cy = config.focal_px, 0.5 * (W - 1), 0.5 * (H - 1)
        a = (np.arange(W) - cx) / f            # east per unit depth, per column
        b = (np.arange(H) - cy) / f            # south per unit depth, per row
        js = np.array([v[0] for v in view])
        d_floor = cam[2] - self.style.ground_z
        dx_in, dx_out = _slabs(self._x0[js], self._x1[js], cam[0], a)
        dy_in, dy_out = _slabs(self._y0[js], self._y1[js], cam[1], -b)
        np.minimum(dx_out, d_floor, out=dx_out)
        d_tops = np.maximum(cam[2] - self._top[js], _NEAR_M)
        has_top = cam[2] - self._top[js] >= _NEAR_M
        texel = self._tex_side / self._top_side_m
        cols = np.floor((cam[0] + d_tops[:, None] * a - self._x0[js, None]) * texel)
        rows = np.floor((self._y1[js, None] - cam[1] + d_tops[:, None] * b) * texel)
        cols = np.clip(cols, 0, self._tex_side - 1).astype(np.intp)
        rows = np.clip(rows, 0, self._tex_side - 1).astype(np.intp)
        for k, (j, c0, c1, r0, r1) in enumerate(view):
            d_top = d_tops[k]
            d_in = np.maximum(dy_in[k, r0:r1, None], dx_in[k, None, c0:c1])
            np.maximum(d_in, d_top, out=d_in)
            d_out = np.minimum(dy_out[k, r0:r1, None], dx_out[k, None, c0:c1])
            hit_z = cam[2] - d_in
            heights = height[r0:r1, c0:c1]
            hit = (d_in <= d_out) & (hit_z > heights)
            if has_top[k]:
                texels = self._tops[j].take(rows[k, r0:r1], 0).take(cols[k, c0:c1], 1)
                colour = np.where(d_in == d_top, texels, self._side)
            else:
                colour = self._side
            np.copyto(labels[r0:r1, c0:c1], colour, where=hit)
            np.copyto(heights, hit_z, where=hit)

    def close(self) -> None:
        """Nothing to release (the same interface as MarkerWorld)."""

    def __enter__(self) -> RaycastWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
