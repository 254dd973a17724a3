"""Active structure from motion: the excitation norm (3), its gradient (5), the weighted sum (6)
and the autonomous velocity law (4) used as the "autopilot" baseline.

All functions take bearings s as an (N, 3) array of unit vectors in the camera frame and a
camera-frame linear velocity v (3,).
"""

from __future__ import annotations

import numpy as np

from activeteleop.protocol import frames


def excitation_norm(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """||Omega|| = v^T v - (s^T v)^2 for each feature, eq. (3); shape (N,)."""
    return v @ v - (s @ v) ** 2


def excitation_gradient(s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """J_v = 2 v^T (I - s s^T), the gradient of (3) w.r.t. v for each feature, eq. (5); (N, 3)."""
    return 2.0 * (v[None, :] - s * (s @ v)[:, None])


def weighted_gradient(s: np.ndarray, v: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """J_v = sum_i W_i J_v,i, eq. (6); returns the camera-frame row vector (3,) (zero for no
    features)."""
    return weights @ excitation_gradient(s, v)


def planar_gradient(s: np.ndarray, v_plane: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """J_bar_v = P J_v (12): the weighted gradient (6) in the world frame, projected on the flight
    plane; v_plane is the planar world velocity of the UAV (2,). Returns (2,)."""
    v_cam = frames.planar_velocity_in_camera(v_plane)
    J_cam = weighted_gradient(s, v_cam, weights)
    return frames.PLANE_PROJECTION @ frames.camera_to_world(J_cam)


def autopilot_acceleration(
    v: np.ndarray, J_v: np.ndarray, speed_ref: float, k1: float, k2: float
) -> np.ndarray:
    """Velocity law (4): v' = v/||v||^2 k1 (kappa_des - kappa) + k2 (I - v v^T/||v||^2) J_v^T.

    kappa = v^T v / 2 and kappa_des = speed_ref^2 / 2. The first (higher-priority) term holds the
    speed at speed_ref; the second follows the gradient J_v in its null space. The paper prints
    ||v|| in the projector's denominator; ||v||^2 is what makes it a projector. Works for any
    dimension (the planar autopilot passes J_bar_v and the planar v).
    """
    speed_sq = float(v @ v)
    if speed_sq < 1e-12:
        return np.zeros_like(v)
    kappa = 0.5 * speed_sq
    kappa_des = 0.5 * speed_ref**2
    null_space = np.eye(v.shape[0]) - np.outer(v, v) / speed_sq
    return v / speed_sq * k1 * (kappa_des - kappa) + k2 * null_space @ J_v
