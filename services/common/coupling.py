"""Master-slave coupling: v_s = Q r_m (11), the assistive force F_a (12), and (13).

Q = [I2 0] selects the first two master DOFs (east, north). A velocity scale kappa (m/s per m of
r_m) maps the small workspace of the device onto the UAV's speed range: v_s = kappa Q r_m. The
paper's r_m ~ K x_m with a "desired gain K" is this scale; it changes no result because
F_m^T r_m = F_a^T Q r_m = F_a^T v_s / kappa is still zero.
"""

from __future__ import annotations

import numpy as np

#: Degrees of freedom of the master device's end effector (3 translations, 3 rotations), (7).
DOF = 6

Q = np.zeros((2, DOF))
Q[0, 0] = Q[1, 1] = 1.0



def slave_velocity(r_m: np.ndarray, velocity_scale: float) -> np.ndarray:
    """v_s = kappa Q r_m, eq. (11) (13)."""
    return velocity_scale * (Q @ r_m)


def null_space_projector(v_s: np.ndarray) -> np.ndarray:
    """A/k = I2 - v_s v_s^T / (v_s^T v_s) of (12).

    At v_s = 0 (or a v_s.v_s that underflows) the projector is undefined; the identity is used,
    and F_a^T v_s = 0 holds there anyway.
    """
    speed_sq = float(v_s @ v_s)
    if not speed_sq >= np.finfo(float).tiny:
        return np.eye(2)
    return np.eye(2) - np.outer(v_s, v_s) / speed_sq


def clamp_norm(f: np.ndarray, limit: float) -> np.ndarray:
    """Scale f down to norm <= limit (direction kept); non-finite input becomes zero.

    Raises ValueError unless limit is finite and >= 0.
    """
    if not (np.isfinite(limit) and limit >= 0):
        raise ValueError(f"a norm limit must be finite and >= 0, got {limit}")
    if not np.all(np.isfinite(f)):
        return np.zeros_like(f)
    norm = float(np.linalg.norm(f))
    if norm > limit:
        return f * (limit / norm)
    return f


def assistive_force(j_bar: np.ndarray, v_s: np.ndarray, gain: float, limit: float) -> np.ndarray:
    """F_a = k (I2 - v_s v_s^T / v_s^T v_s) J_bar_v^T, eq. (12), clamped to |F_a| <= limit.

    Clamping scales the vector, so F_a^T v_s = 0 still holds. Non-finite input gives zero.
    """
    if not np.all(np.isfinite(v_s)):
        return np.zeros(2)
    projected = null_space_projector(v_s) @ np.asarray(j_bar, dtype=float)
    return clamp_norm(gain * projected, limit)


def master_force(f_a: np.ndarray) -> np.ndarray:
    """F_m = Q^T F_a, eq. (13)."""
    return Q.T @ f_a
