"""Bearing and inverse-depth dynamics of a static point seen by a moving camera (paper (1)-(2)).

The state of feature i is x_i = (s_i, chi_i): the unit bearing s in the camera frame and the
inverse distance chi = 1/||P||. All functions are batched over a leading axis of N features.
The discrete model is the explicit Euler step of (1) with the velocity held over the step.
"""

from __future__ import annotations

import numpy as np

STATE_DIM = 4
MEAS_DIM = 3


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrix [w]x of a 3-vector, so that skew(w) @ a = w x a."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def continuous_dynamics(x: np.ndarray, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Time derivative of the states (N, 4), eq. (1)-(2).

    s' = s x omega + Omega^T chi with Omega = -v^T (I - s s^T), and chi' = chi^2 s^T v.
    """
    s = x[:, :3]
    chi = x[:, 3]
    s_dot_v = s @ v
    s_dot = np.cross(s, omega) - chi[:, None] * (v[None, :] - s * s_dot_v[:, None])
    chi_dot = chi**2 * s_dot_v
    return np.concatenate([s_dot, chi_dot[:, None]], axis=1)


def transition(x: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """Discrete transition x_{k+1} = x_k + dt f(x_k, v, omega) (explicit Euler of (1))."""
    return x + dt * continuous_dynamics(x, v, omega)


def state_jacobian(x: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """dF/dx of the discrete transition, shape (N, 4, 4).

    d(s')/ds = -[omega]x + chi ((s.v) I + s v^T),  d(s')/dchi = -(I - s s^T) v,
    d(chi')/ds = chi^2 v^T,                        d(chi')/dchi = 2 chi s.v.
    """
    n = x.shape[0]
    s = x[:, :3]
    chi = x[:, 3]
    s_dot_v = s @ v
    A = np.zeros((n, STATE_DIM, STATE_DIM))
    A[:, :3, :3] = chi[:, None, None] * (
        s_dot_v[:, None, None] * np.eye(3) + s[:, :, None] * v[None, None, :]
    )
    A[:, :3, :3] -= skew(omega)
    A[:, :3, 3] = -(v[None, :] - s * s_dot_v[:, None])
    A[:, 3, :3] = (chi**2)[:, None] * v[None, :]
    A[:, 3, 3] = 2.0 * chi * s_dot_v
    F = dt * A
    F[:, 0, 0] += 1.0
    F[:, 1, 1] += 1.0
    F[:, 2, 2] += 1.0
    F[:, 3, 3] += 1.0
    return F


def input_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """dF/dv of the discrete transition, shape (N, 4, 3): dt (-chi (I - s s^T); chi^2 s^T)."""
    n = x.shape[0]
    s = x[:, :3]
    chi = x[:, 3]
    G = np.empty((n, STATE_DIM, 3))
    G[:, :3, :] = -chi[:, None, None] * (np.eye(3) - s[:, :, None] * s[:, None, :])
    G[:, 3, :] = (chi**2)[:, None] * s
    return dt * G


def rate_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """dF/domega of the discrete transition, shape (N, 4, 3): dt ([s]x; 0)."""
    n = x.shape[0]
    s = x[:, :3]
    G = np.zeros((n, STATE_DIM, 3))
    G[:, 0, 1] = -s[:, 2]
    G[:, 0, 2] = s[:, 1]
    G[:, 1, 0] = s[:, 2]
    G[:, 1, 2] = -s[:, 0]
    G[:, 2, 0] = -s[:, 1]
    G[:, 2, 1] = s[:, 0]
    return dt * G


def measurement(x: np.ndarray) -> np.ndarray:
    """Measurement model h(x) = s (the camera measures the bearing)."""
    return x[:, :3]


def measurement_jacobian() -> np.ndarray:
    """H = dh/dx = [I3 0], shared by every feature."""
    H = np.zeros((MEAS_DIM, STATE_DIM))
    H[:, :3] = np.eye(3)
    return H


def cartesian_from_state(x: np.ndarray) -> np.ndarray:
    """Camera-frame point P = s / chi, shape (N, 3)."""
    return x[:, :3] / x[:, 3:4]


def cartesian_jacobian(x: np.ndarray) -> np.ndarray:
    """d(s/chi)/d(s, chi), shape (N, 3, 4): (I / chi, -s / chi^2)."""
    n = x.shape[0]
    chi = x[:, 3]
    J = np.zeros((n, 3, STATE_DIM))
    J[:, :3, :3] = np.eye(3)[None] / chi[:, None, None]
    J[:, :, 3] = -x[:, :3] / (chi**2)[:, None]
    return J


def state_from_cartesian(p: np.ndarray) -> np.ndarray:
    """(s, chi) from camera-frame points P (N, 3): s = P/||P||, chi = 1/||P||."""
    dist = np.linalg.norm(p, axis=1)
    return np.concatenate([p / dist[:, None], (1.0 / dist)[:, None]], axis=1)


def state_from_cartesian_jacobian(p: np.ndarray) -> np.ndarray:
    """d(s, chi)/dP, shape (N, 4, 3): (chi (I - s s^T); -chi^2 s^T)."""
    dist = np.linalg.norm(p, axis=1)
    s = p / dist[:, None]
    chi = 1.0 / dist
    J = np.empty((p.shape[0], STATE_DIM, 3))
    J[:, :3, :] = chi[:, None, None] * (np.eye(3) - s[:, :, None] * s[:, None, :])
    J[:, 3, :] = -(chi**2)[:, None] * s
    return J
