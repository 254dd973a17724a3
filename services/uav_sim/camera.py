"""The downward pinhole camera: which features it sees and their noisy bearings.

Default intrinsics: 640 x 480 pixels with a 90 degree horizontal field of view, so
fx = fy = 320 px and a 73.7 degree vertical field of view; at 32 m over flat ground it sees a
64 m x 48 m footprint. Bearing noise is isotropic on the sphere: s_meas = normalise(s + n) with
n ~ N(0, sigma^2 I3), sigma = 3e-3 rad (about 1 px at the image centre).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import frames


@dataclass(frozen=True)
class CameraConfig:
    width: int = 640
    height: int = 480
    hfov_deg: float = 90.0
    bearing_std: float = 3e-3
    always_in_view: bool = False

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width / np.tan(np.radians(0.5 * self.hfov_deg))

    def intrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV calibration (K (3, 3), distortion (5,) zeros) of this ideal pinhole.

        Pixel centres sit at integer coordinates (OpenCV), so the principal point is the image
        centre ((width - 1) / 2, (height - 1) / 2) and u - cx, v - cy are the centred
        coordinates f x / z, f y / z that `visible` compares with half the image size.
        """
        f = self.focal_px
        K = np.array(
            [[f, 0.0, 0.5 * (self.width - 1)], [0.0, f, 0.5 * (self.height - 1)], [0.0, 0.0, 1.0]]
        )
        return K, np.zeros(5)


def true_bearings(camera_position: np.ndarray, features_w: np.ndarray) -> np.ndarray:
    """Camera-frame unit bearings (N, 3) from the camera centre to world points (N, 3)."""
    p_c = frames.world_to_camera(features_w - camera_position)
    return p_c / np.linalg.norm(p_c, axis=1, keepdims=True)


def true_inverse_depth(camera_position: np.ndarray, features_w: np.ndarray) -> np.ndarray:
    """chi = 1/||P|| of each world point seen from the camera centre, (N,)."""
    return 1.0 / np.linalg.norm(features_w - camera_position, axis=1)


def visible(config: CameraConfig, bearings: np.ndarray) -> np.ndarray:
    """Mask (N,) of the bearings that project inside the image (in front of the camera)."""
    in_front = bearings[:, 2] > 1e-6
    if config.always_in_view:
        return in_front
    z = np.where(in_front, bearings[:, 2], 1.0)
    f = config.focal_px
    u = f * bearings[:, 0] / z
    v = f * bearings[:, 1] / z
    return in_front & (np.abs(u) < 0.5 * config.width) & (np.abs(v) < 0.5 * config.height)


def observe(
    config: CameraConfig,
    camera_position: np.ndarray,
    features_w: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the visible features and their noisy unit bearings (M, 3)."""
    s = true_bearings(camera_position, features_w)
    idx = np.flatnonzero(visible(config, s))
    noisy = s[idx] + rng.normal(0.0, config.bearing_std, (idx.size, 3))
    return idx, noisy / np.linalg.norm(noisy, axis=1, keepdims=True)
