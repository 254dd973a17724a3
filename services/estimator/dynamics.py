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


def _rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states (N, 4) as contiguous component rows: bearings s (3, N) and chi (N,).

    The batched functions below work component-major, a (3, N) or (4, 4, N) array holding one
    contiguous vector per component, so that each term of (1)-(2) and of its Jacobians is one
    vector operation; they return feature-major arrays, (N, 4) or (N, 4, 4), as documented.
    """
    rows = x.T.copy()
    return rows[:3], rows[3]


def _dynamics_rows(
    s: np.ndarray, chi: np.ndarray, v: np.ndarray, omega: np.ndarray
) -> np.ndarray:
    """Eq. (1)-(2) component-major: (s', chi') as a (4, N) array, from s (3, N) and chi (N,)."""
    s_dot_v = v @ s
    f = np.empty((STATE_DIM, chi.shape[0]))
    # s' = s x omega - chi (v - s (s.v)), with s x omega = -[omega]x s
    f[:3] = skew(omega) @ s
    np.negative(f[:3], out=f[:3])
    f[:3] -= chi * (v[:, None] - s * s_dot_v)
    # chi' = chi^2 s.v
    f[3] = chi**2 * s_dot_v
    return f


def continuous_dynamics(x: np.ndarray, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Time derivative of the states (N, 4), eq. (1)-(2).

    s' = s x omega + Omega^T chi with Omega = -v^T (I - s s^T), and chi' = chi^2 s^T v.
    """
    s, chi = _rows(x)
    return np.ascontiguousarray(_dynamics_rows(s, chi, v, omega).T)


def transition(x: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """Discrete transition x_{k+1} = x_k + dt f(x_k, v, omega) (explicit Euler of (1))."""
    s, chi = _rows(x)
    f = _dynamics_rows(s, chi, v, omega)
    f *= dt
    return x + f.T


def _state_jacobian_rows(
    s: np.ndarray, chi: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float
) -> np.ndarray:
    """F = I + dt A of the discrete transition, component-major (4, 4, N); see state_jacobian."""
    s_dot_v = v @ s
    F = np.empty((STATE_DIM, STATE_DIM, chi.shape[0]))
    # A_ss = d(s')/ds = chi ((s.v) I + s v^T) - [omega]x
    A_ss = F[:3, :3]
    np.multiply(s[:, None, :], v[None, :, None], out=A_ss)
    for i in range(3):
        A_ss[i, i] += s_dot_v
    A_ss *= chi
    A_ss -= skew(omega)[:, :, None]
    # A_schi = d(s')/dchi = -(I - s s^T) v
    np.multiply(s, s_dot_v, out=F[:3, 3])
    F[:3, 3] -= v[:, None]
    # A_chis = d(chi')/ds = chi^2 v^T and A_chichi = d(chi')/dchi = 2 chi s.v
    np.multiply(v[:, None], chi**2, out=F[3, :3])
    np.multiply(2.0 * chi, s_dot_v, out=F[3, 3])
    F *= dt
    for i in range(STATE_DIM):
        F[i, i] += 1.0
    return F


def state_jacobian(x: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """dF/dx of the discrete transition, shape (N, 4, 4): F = I + dt A with

    d(s')/ds = -[omega]x + chi ((s.v) I + s v^T),  d(s')/dchi = -(I - s s^T) v,
    d(chi')/ds = chi^2 v^T,                        d(chi')/dchi = 2 chi s.v.
    """
    s, chi = _rows(x)
    return np.ascontiguousarray(_state_jacobian_rows(s, chi, v, omega, dt).transpose(2, 0, 1))


def _input_jacobian_rows(s: np.ndarray, chi: np.ndarray, dt: float) -> np.ndarray:
    """dF/dv = dt (-chi (I - s s^T); chi^2 s^T), component-major (4, 3, N)."""
    G = np.empty((STATE_DIM, 3, chi.shape[0]))
    # -chi (I - s s^T) = chi (s s^T - I)
    G_s = G[:3]
    np.multiply(s[:, None, :], s[None, :, :], out=G_s)
    for i in range(3):
        G_s[i, i] -= 1.0
    G_s *= chi
    np.multiply(chi**2, s, out=G[3])
    G *= dt
    return G


def input_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """dF/dv of the discrete transition, shape (N, 4, 3): dt (-chi (I - s s^T); chi^2 s^T)."""
    s, chi = _rows(x)
    return np.ascontiguousarray(_input_jacobian_rows(s, chi, dt).transpose(2, 0, 1))


def _rate_jacobian_rows(s: np.ndarray, dt: float) -> np.ndarray:
    """dF/domega = dt ([s]x; 0), component-major (4, 3, N)."""
    G = np.zeros((STATE_DIM, 3, s.shape[1]))
    G[0, 1] = -s[2]
    G[0, 2] = s[1]
    G[1, 0] = s[2]
    G[1, 2] = -s[0]
    G[2, 0] = -s[1]
    G[2, 1] = s[0]
    G *= dt
    return G


def rate_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """dF/domega of the discrete transition, shape (N, 4, 3): dt ([s]x; 0)."""
    s, _ = _rows(x)
    return np.ascontiguousarray(_rate_jacobian_rows(s, dt).transpose(2, 0, 1))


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
