"""Batched extended Kalman filter on the bearing/inverse-depth state of N features (Sec. II).

One call steps every feature at once: states are an (N, 4) array and covariances (N, 4, 4).
The filter follows filterpy's ExtendedKalmanFilter step for step (predict: P = F P F^T + Q;
update: Joseph form), so that the two agree to rounding; after each step the bearing is
renormalised to the unit sphere.

How it is made fast (the math is unchanged): the per-feature Jacobians and Q are built
component-major (one contiguous vector per matrix entry, see dynamics._rows); the 4x4 products
are stacked matmuls of C-contiguous operands, since a transposed view sends numpy's matmul down
a loop about three times slower; H = [I3 0] is applied by slicing (P H^T = P[:, :, :3],
H P = P[:, :3, :]); dead temporaries are freed or written over. The three (N, 4, 4) temporaries
of predict are one allocation: with glibc's malloc, that block then stays in the heap between
steps instead of the heap being trimmed and re-faulted page by page every step (about 600 page
faults, 0.7 ms, per step at N = 10,000 otherwise).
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


def _sandwich_rows(G: np.ndarray, N: np.ndarray) -> np.ndarray:
    """G N G^T for component-major G (4, m, n) and one (m, m) matrix N, as (4, 4, n)."""
    GN = np.ascontiguousarray((N.T @ G).transpose(2, 0, 1))  # row i of G N is N^T (row i of G)
    return (GN @ np.ascontiguousarray(G.transpose(2, 1, 0))).transpose(1, 2, 0)


def _process_cov_rows(s: np.ndarray, chi: np.ndarray, noise: EKFNoise, dt: float) -> np.ndarray:
    """Q = G N_v G^T + G_w N_w G_w^T + Q_add of every feature, component-major (4, 4, N).

    G = dF/dv = dt (chi (s s^T - I); chi^2 s^T) (dynamics.input_jacobian), so with u = N_v s,
    w = N_v^T s and q = s^T N_v s the blocks of G N_v G^T are, written out,
        ss:      (dt chi)^2 (s s^T - I) N_v (s s^T - I) = (dt chi)^2 (q s s^T - s w^T - u s^T + N_v)
        s chi:   (dt chi)^2 chi (s s^T - I) N_v s = (dt chi)^2 chi (q s - u)
        chi s:   (dt chi)^2 chi s^T N_v (s s^T - I) = (dt chi)^2 chi (q s - w)^T
        chi chi: (dt chi)^2 chi^2 q.
    This needs no symmetry of N_v and no unit ||s||. G_w N_w G_w^T (zero for the paper's camera
    of constant orientation) is a plain stacked product.
    """
    N_v = noise.velocity_cov
    u = N_v @ s
    w = N_v.T @ s
    q = np.einsum("in,in->n", s, u)
    c2 = (dt * chi) ** 2
    Q = np.empty((dynamics.STATE_DIM, dynamics.STATE_DIM, chi.shape[0]))
    # ss block: s (q s - w)^T - u s^T + N_v, one row i at a time
    qs_w = q * s - w
    for i in range(3):
        np.multiply(s[i], qs_w, out=Q[i, :3])
        Q[i, :3] -= u[i] * s
        Q[i, :3] += N_v[i][:, None]
    Q[:3, :3] *= c2
    np.multiply(q * s - u, c2 * chi, out=Q[:3, 3])
    np.multiply(qs_w, c2 * chi, out=Q[3, :3])
    np.multiply(c2 * chi**2, q, out=Q[3, 3])
    if np.any(noise.rate_cov):
        Q += _sandwich_rows(dynamics._rate_jacobian_rows(s, dt), noise.rate_cov)
    Q += noise.additive_process_cov(dt)[:, :, None]
    return Q


def process_cov(x: np.ndarray, noise: EKFNoise, dt: float) -> np.ndarray:
    """Q_k = G N_v G^T + G_w N_w G_w^T + Q_add for every feature, shape (N, 4, 4).

    G = dF/dv and G_w = dF/domega are the input Jacobians of the discrete transition of (1).
    """
    s, chi = dynamics._rows(x)
    return np.ascontiguousarray(_process_cov_rows(s, chi, noise, dt).transpose(2, 0, 1))


def _normalise_rows(rows: np.ndarray) -> None:
    """Divide the bearing rows (0, 1, 2) of component-major states by the bearing norm."""
    norm = np.sqrt(rows[0] ** 2 + rows[1] ** 2 + rows[2] ** 2)
    for i in range(3):
        rows[i] /= norm


def normalise_bearings(x: np.ndarray) -> np.ndarray:
    """Project the bearing part of each state back onto the unit sphere (in place), return x."""
    _normalise_rows(x.T)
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

    x_{k+1} = x_k + dt f(x_k, v, omega) (Euler step of (1)-(2)) and P_{k+1} = F P F^T + Q with
    F = dF/dx and Q = process_cov, both at x_k. Returns new arrays (x, P); x is renormalised so
    that ||s|| = 1.
    """
    s, chi = dynamics._rows(x)
    # F, F^T and F P, allocated together (see the module docstring)
    F, F_T, FP = np.empty((3,) + P.shape)
    F_rows = dynamics._state_jacobian_rows(s, chi, v, omega, dt)
    F[...] = F_rows.transpose(2, 0, 1)
    F_T[...] = F_rows.transpose(2, 1, 0)
    del F_rows
    np.matmul(F, P, out=FP)
    P_new = FP @ F_T  # F P F^T
    P_new += _process_cov_rows(s, chi, noise, dt).transpose(2, 0, 1)
    # x + dt f(x, v, omega), component-major, then ||s|| = 1
    x_rows = dynamics._dynamics_rows(s, chi, v, omega)
    x_rows *= dt
    x_rows[:3] += s
    x_rows[3] += chi
    _normalise_rows(x_rows)
    return np.ascontiguousarray(x_rows.T), P_new


def _inverse_sym3_rows(S: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Inverse of symmetric 3x3 matrices by the adjugate formula, component-major (3, 3, N).

    out may be S itself: every cofactor is computed before the first entry is written.
    """
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e = S[1, 1], S[1, 2]
    f = S[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    for cofactor in (c00, c01, c02, c11, c12, c22):
        cofactor /= det
    inv = np.empty_like(S) if out is None else out
    inv[0, 0] = c00
    inv[0, 1] = inv[1, 0] = c01
    inv[0, 2] = inv[2, 0] = c02
    inv[1, 1] = c11
    inv[1, 2] = inv[2, 1] = c12
    inv[2, 2] = c22
    return inv


def update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, noise: EKFNoise
) -> tuple[np.ndarray, np.ndarray]:
    """EKF update of all features with measured bearings z (N, 3), h(x) = s, H = [I3 0].

    S = H P H^T + R, K = P H^T S^-1, x+ = x + K (z - s), and the covariance in the Joseph form
    (I - KH) P (I - KH)^T + K R K^T, as filterpy does. With H = [I3 0], P H^T = P[:, :, :3] and
    H P = P[:, :3, :], which the products below use. Returns new arrays (x, P); x is renormalised
    so that ||s|| = 1.
    """
    R = noise.measurement_cov()
    S_rows = P[:, :3, :3].transpose(1, 2, 0).copy()
    S_rows += R[:, :, None]  # S = H P H^T + R
    S_inv = np.ascontiguousarray(_inverse_sym3_rows(S_rows, out=S_rows).transpose(2, 0, 1))
    del S_rows
    K = P[:, :, :3] @ S_inv  # K = P H^T S^-1
    del S_inv
    K_T = np.ascontiguousarray(K.transpose(0, 2, 1))
    x_new = x + np.einsum("nj,nji->ni", z - x[:, :3], K_T)  # x + K (z - h(x))
    # (I - KH) P = P - K (H P)
    IKH_P = K @ P[:, :3, :]
    np.subtract(P, IKH_P, out=IKH_P)
    # (I - KH) P (I - KH)^T + K R K^T = (I - KH) P - ((I - KH) P H^T) K^T + K R K^T
    #                                 = (I - KH) P - C K^T,  C = (I - KH) P H^T - K R,
    # with R = sigma^2 I; C is written over K, which is not needed any more
    C = np.multiply(K, -(noise.bearing_std**2), out=K)
    for j in range(3):  # column j of (I - KH) P H^T is column j of (I - KH) P
        C[:, :, j] += IKH_P[:, :, j]
    P_new = np.subtract(IKH_P, C @ K_T, out=IKH_P)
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
