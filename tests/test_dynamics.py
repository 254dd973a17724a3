"""Equations (1)-(2) against the motion of a real point seen from a moving, rotating camera."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from activeteleop.services.estimator import dynamics


def true_state(t, p_w, v_w, R0, omega_c) -> np.ndarray:
    """(s, chi) of the static point p_w from a camera at v_w t turning at omega_c (body)."""
    R = R0 * Rotation.from_rotvec(omega_c * t)
    p = R.inv().apply(p_w - v_w * t)
    return np.concatenate([p / np.linalg.norm(p), [1.0 / np.linalg.norm(p)]])


def test_bearing_dynamics_match_the_true_point_motion():
    """A static world point P_w seen from a camera at c(t) with orientation R(t): the camera-frame
    point is P = R^T (P_w - c). Differentiating its bearing and inverse distance numerically
    must give (1)-(2) evaluated with the camera-frame velocities v = R^T c' and omega."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        p_w = rng.uniform(-20, 20, 3) + np.array([0.0, 0.0, -25.0])
        v_w = rng.normal(size=3) * 2.0
        omega_c = rng.normal(size=3) * 0.3
        R0 = Rotation.from_rotvec(rng.normal(size=3) * 0.2)
        args = (p_w, v_w, R0, omega_c)
        h = 1e-5
        numeric = (true_state(h, *args) - true_state(-h, *args)) / (2 * h)
        v_c = R0.inv().apply(v_w)
        model = dynamics.continuous_dynamics(true_state(0.0, *args)[None], v_c, omega_c)[0]
        np.testing.assert_allclose(model, numeric, rtol=1e-6, atol=1e-9)


def test_transition_is_the_euler_step_of_the_dynamics():
    rng = np.random.default_rng(1)
    s = rng.normal(size=(5, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    x = np.column_stack([s, rng.uniform(0.03, 0.06, 5)])
    v, omega, dt = rng.normal(size=3), rng.normal(size=3) * 0.1, 1 / 30
    np.testing.assert_allclose(
        dynamics.transition(x, v, omega, dt),
        x + dt * dynamics.continuous_dynamics(x, v, omega),
        rtol=1e-12, atol=1e-15,
    )
