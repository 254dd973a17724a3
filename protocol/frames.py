"""Frame conventions: the one place where world, camera and master axes are defined.

- World frame W: ENU (x east, y north, z up), metres. The UAV flies in the plane z = altitude.
- Camera frame C: the downward camera of the paper (Sec. III) with constant orientation:
  x_C = east, y_C = south, z_C = down (optical axis). A point below the UAV has z_C > 0.
- Master frame: the first two device DOFs map to world east and north through Q (11).
- NED (north, east, down), MAVLink's local frame, appears only in the MAVLink bridge, through
  `enu_ned` (the one place where the two are converted).
- Time: seconds as float inside nodes.
"""

from __future__ import annotations

import numpy as np

#: Rotation taking camera-frame vectors into the world frame (columns are the camera axes in W).
R_WORLD_FROM_CAMERA = np.array(
    [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
)
R_CAMERA_FROM_WORLD = R_WORLD_FROM_CAMERA.T

#: Projection P of (12): keeps the components of a world vector that lie in the flight plane.
PLANE_PROJECTION = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def world_to_camera(vectors_w: np.ndarray) -> np.ndarray:
    """Rotate world-frame vectors (..., 3) into the camera frame."""
    return vectors_w @ R_WORLD_FROM_CAMERA


def camera_to_world(vectors_c: np.ndarray) -> np.ndarray:
    """Rotate camera-frame vectors (..., 3) into the world frame."""
    return vectors_c @ R_CAMERA_FROM_WORLD


def planar_to_world(v_plane: np.ndarray) -> np.ndarray:
    """Lift a planar world velocity (..., 2) to 3D with zero vertical component."""
    v_plane = np.asarray(v_plane, dtype=float)
    return np.concatenate([v_plane, np.zeros(v_plane.shape[:-1] + (1,))], axis=-1)


def planar_velocity_in_camera(v_plane: np.ndarray) -> np.ndarray:
    """Camera-frame linear velocity of a camera moving with planar world velocity v_plane."""
    return world_to_camera(planar_to_world(v_plane))


def enu_ned(vectors: np.ndarray) -> np.ndarray:
    """ENU (east, north, up) vectors (..., 3) as NED (north, east, down), or NED as ENU: the
    same swap of x and y with z negated, its own inverse. For positions (about a shared
    origin), velocities and accelerations alike."""
    v = np.asarray(vectors, dtype=float)
    if v.shape[-1] != 3:
        raise ValueError(f"enu_ned needs vectors of 3 components, got shape {v.shape}")
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)
