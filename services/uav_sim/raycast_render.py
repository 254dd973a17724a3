"""The marker world rendered by casting each pixel's ray at the pillars (numpy, no GPU).

The same world and image as render.MarkerWorld (pybullet's TinyRenderer), found exactly and
8 to 15 times faster for this scene (1.4 ms a 320 x 240 frame against 11, 2.9 ms at
640 x 480 against 43, over the 225-feature grid; `activeteleop bench vision`): the camera is
level and looks straight down, and every object is an axis-aligned box (a pillar) over a flat
ground. Then the ray through pixel (u, v) is, at depth d (= z_C),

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
plane (NEAR_M, 0.5 m) down, as pybullet clips it. The rays are the closed form of the
orientation of `frames` (R_WORLD_FROM_CAMERA: x_C east, y_C south, z_C down); another
orientation would need the general ray-box test.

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
    NEAR_M,
    MarkerStyle,
    check_features,
    marker_texture,
    texture_layout,
)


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


def _pinhole(config: CameraConfig) -> tuple[float, float, float]:
    """(f, cx, cy) of the camera's intrinsics."""
    K, _ = config.intrinsics()
    return float(K[0, 0]), float(K[0, 2]), float(K[1, 2])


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
        self._tex_side = texture_layout(st)[0]
        # the tops are grey (marker_texture): their levels, and every colour of the image, the
        # ground and the sides first; the frame is drawn in one channel of indices into them and
        # coloured at the end by a look-up table
        tops = np.array([marker_texture(i, st)[: self._tex_side, :, 0] for i in self.ids],
                        np.uint8).reshape(-1, self._tex_side, self._tex_side)
        levels, top_index = np.unique(tops, return_inverse=True)
        self._ground, self._side = np.uint8(0), np.uint8(1)
        self._tops = (top_index.reshape(tops.shape) + 2).astype(np.uint8)
        lut = np.zeros((256, 3), np.uint8)
        lut[0], lut[1] = st.ground_rgb8, st.side_rgb8
        lut[2: 2 + levels.size] = levels[:, None]
        self._lut_rgb = lut[None]
        self._lut_gray = cv2.cvtColor(lut[None], cv2.COLOR_RGB2GRAY)[0]
        self._top_side_m = st.top_side_m
        half = 0.5 * self._top_side_m
        self._x0, self._x1 = self.features_w[:, 0] - half, self.features_w[:, 0] + half
        self._y0, self._y1 = self.features_w[:, 1] - half, self.features_w[:, 1] + half
        self._top = self.features_w[:, 2]

    def _in_view(self, cam: np.ndarray, config: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
        """The pillars whose image box meets the image (k,) and their boxes (k, 4): first and
        past-last column, first and past-last row, the box of the projected top and bottom
        corners. None in view when the camera is within the near plane of the ground."""
        d_floor = cam[2] - self.style.ground_z
        if d_floor <= NEAR_M:
            return np.zeros(0, np.intp), np.zeros((0, 4), int)
        f, cx, cy = _pinhole(config)
        # a pillar rising above the camera is seen from the near plane down (as by pybullet)
        depth = np.stack([np.maximum(cam[2] - self._top, NEAR_M),
                          np.full_like(self._top, d_floor)])
        u0 = cx + f * (self._x0 - cam[0]) / depth
        u1 = cx + f * (self._x1 - cam[0]) / depth
        v0 = cy - f * (self._y1 - cam[1]) / depth
        v1 = cy - f * (self._y0 - cam[1]) / depth
        c0 = np.maximum(np.ceil(np.minimum(u0[0], u0[1])), 0).astype(int)
        c1 = np.minimum(np.floor(np.maximum(u1[0], u1[1])), config.width - 1).astype(int) + 1
        r0 = np.maximum(np.ceil(np.minimum(v0[0], v0[1])), 0).astype(int)
        r1 = np.minimum(np.floor(np.maximum(v1[0], v1[1])), config.height - 1).astype(int) + 1
        keep = np.flatnonzero((c0 < c1) & (r0 < r1))
        return keep, np.column_stack([c0[keep], c1[keep], r0[keep], r1[keep]])

    def render(self, camera_position: np.ndarray, config: CameraConfig | None = None,
               gray: bool = False) -> np.ndarray:
        """The camera image at camera_position (world, m): (H, W, 3) RGB uint8, or (H, W) uint8
        when gray. Row 0 is the northern edge, column 0 the western edge."""
        config = config or CameraConfig(width=320, height=240)
        cam = np.asarray(camera_position, dtype=float)
        H, W = config.height, config.width
        labels = np.full((H, W), self._ground, np.uint8)
        height = np.full((H, W), self.style.ground_z)
        js, boxes = self._in_view(cam, config)
        if js.size:
            self._cast(cam, config, js, boxes, labels, height)
        if gray:
            return cv2.LUT(labels, self._lut_gray)
        return cv2.LUT(cv2.merge((labels, labels, labels)), self._lut_rgb)

    def _cast(self, cam: np.ndarray, config: CameraConfig, js: np.ndarray, boxes: np.ndarray,
              labels: np.ndarray, height: np.ndarray) -> None:
        """Draw the pillars js in their image boxes into labels (colour indices) by the height
        buffer."""
        f, cx, cy = _pinhole(config)
        a = (np.arange(config.width) - cx) / f     # east per unit depth, per column
        b = (np.arange(config.height) - cy) / f    # south per unit depth, per row
        d_floor = cam[2] - self.style.ground_z
        dx_in, dx_out = _slabs(self._x0[js], self._x1[js], cam[0], a)
        dy_in, dy_out = _slabs(self._y0[js], self._y1[js], cam[1], -b)
        np.minimum(dx_out, d_floor, out=dx_out)
        d_tops = np.maximum(cam[2] - self._top[js], NEAR_M)
        has_top = cam[2] - self._top[js] >= NEAR_M
        texel = self._tex_side / self._top_side_m
        cols = np.floor((cam[0] + d_tops[:, None] * a - self._x0[js, None]) * texel)
        rows = np.floor((self._y1[js, None] - cam[1] + d_tops[:, None] * b) * texel)
        cols = np.clip(cols, 0, self._tex_side - 1).astype(np.intp)
        rows = np.clip(rows, 0, self._tex_side - 1).astype(np.intp)
        for k, (j, (c0, c1, r0, r1)) in enumerate(zip(js.tolist(), boxes.tolist(), strict=True)):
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
