"""Batched extended Kalman filter on the bearing/inverse-depth state of N features (Sec. II).

One call steps every feature at once: states are an (N, 4) array and covariances (N, 4, 4).
The filter follows filterpy's ExtendedKalmanFilter step for step (predict: P = F P F^T + Q;
update: Joseph form), so that the two agree to rounding; after each step the bearing is
renormalised to the unit sphere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from activeteleop.services.estimator import dynamics


@dataclass(frozen=True)
class EKFNoise:
    """Noise model of the filter.

    velocity_cov: N_v, covariance of the measured camera linear velocity (m/s)^2; the paper uses
        0.5 I3 (Sec. VI). It enters the process noise as Q = G N_v G^T.
    rate_cov: covariance of the measured angular velocity (rad/s)^2; zero for the paper's camera
        of constant orientation.
    bearing_std: standard deviation of each bearing component (rad), R = bearing_std^2 I3.
    process_std: small additive process noise on (s, chi) per square root of second, which keeps
        the filter from becoming overconfident through linearisation.
    """

    velocity_cov: np.ndarray
    rate_cov: np.ndarray
    bearing_std: float
    process_std: tuple[float, float] = (1e-5, 1e-5)

    @staticmethod
    def paper(bearing_std: float) -> EKFNoise:
        return EKFNoise(
            velocity_cov=0.5 * np.eye(3), rate_cov=np.zeros((3, 3)), bearing_std=bearing_std
        )

    def measurement_cov(self) -> np.ndarray:
        return self.bearing_std**2 * np.eye(dynamics.MEAS_DIM)

    def additive_process_cov(self, dt: float) -> np.ndarray:
        q_s, q_chi = self.process_std
        return np.diag([q_s**2, q_s**2, q_s**2, q_chi**2]) * dt


def process_cov(x: np.ndarray, noise: EKFNoise, dt: float) -> np.ndarray:
    """Q_k = G N_v G^T + G_w N_w G_w^T + Q_add for every feature, shape (N, 4, 4)."""
    G = dynamics.input_jacobian(x, dt)
    Q = G @ noise.velocity_cov @ G.transpose(0, 2, 1)
    if np.any(noise.rate_cov):
        Gw = dynamics.rate_jacobian(x, dt)
        Q += Gw @ noise.rate_cov @ Gw.transpose(0, 2, 1)
    return Q + noise.additive_process_cov(dt)


def normalise_bearings(x: np.ndarray) -> np.ndarray:
    """Project the bearing part of each state back onto the unit sphere (in place), return x."""
    x[:, :3] /= np.linalg.norm(x[:, :3], axis=1, keepdims=True)
    return x


def predict(
    x: np.ndarray,
    P: np.ndarray,
    v: np.ndarray,
    omega: np.ndarray,
    dt: float,
    noise: EKFNoise,
) -> tuple[np.ndarray, np.ndarray]:
    """EKF prediction of all features with the measured camera velocity (v, omega).

    Returns new arrays (x, P); x is renormalised so that ||s|| = 1.
    """
    F = dynamics.state_jacobian(x, v, omega, dt)
    Q = process_cov(x, noise, dt)
    x_new = dynamics.transition(x, v, omega, dt)
    P_new = F @ P @ F.transpose(0, 2, 1) + Q
    return normalise_bearings(x_new), P_new


def _inverse_sym3(S: np.ndarray) -> np.ndarray:
    """Inverse of a stack of symmetric 3x3 matrices by the adjugate formula."""
    a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 0, 2]
    d, e = S[:, 1, 1], S[:, 1, 2]
    f = S[:, 2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    inv = np.empty_like(S)
    inv[:, 0, 0] = c00
    inv[:, 0, 1] = inv[:, 1, 0] = c01
    inv[:, 0, 2] = inv[:, 2, 0] = c02
    inv[:, 1, 1] = c11
    inv[:, 1, 2] = inv[:, 2, 1] = c12
    inv[:, 2, 2] = c22
    return inv / det[:, None, None]


def update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, noise: EKFNoise
) -> tuple[np.ndarray, np.ndarray]:
    """EKF update of all features with measured bearings z (N, 3), h(x) = s, H = [I3 0].

    The covariance uses the Joseph form (I - KH) P (I - KH)^T + K R K^T, as filterpy does.
    Returns new arrays (x, P); x is renormalised so that ||s|| = 1.
    """
    R = noise.measurement_cov()
    S = P[:, :3, :3] + R
    K = P[:, :, :3] @ _inverse_sym3(S)
    innovation = z - x[:, :3]
    x_new = x + np.einsum("nij,nj->ni", K, innovation)
    I_KH = -K @ dynamics.measurement_jacobian()
    I_KH[:, 0, 0] += 1.0
    I_KH[:, 1, 1] += 1.0
    I_KH[:, 2, 2] += 1.0
    I_KH[:, 3, 3] += 1.0
    P_new = I_KH @ P @ I_KH.transpose(0, 2, 1) + noise.bearing_std**2 * (K @ K.transpose(0, 2, 1))
    return normalise_bearings(x_new), P_new


def initial_state(
    bearings: np.ndarray, chi0: np.ndarray, bearing_std: float, chi_std: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Initial (x, P) of new features (Alg. 2, line 9): s from the measurement, chi = chi0."""
    n = bearings.shape[0]
    x = np.concatenate([bearings, np.broadcast_to(chi0, (n,))[:, None]], axis=1)
    P = np.zeros((n, dynamics.STATE_DIM, dynamics.STATE_DIM))
    P[:, 0, 0] = P[:, 1, 1] = P[:, 2, 2] = bearing_std**2
    P[:, 3, 3] = np.broadcast_to(chi_std, (n,)) ** 2
    return normalise_bearings(x), P
