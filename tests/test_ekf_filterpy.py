"""The batched EKF (ekf.predict / ekf.update on N features at once) against filterpy.

filterpy's ExtendedKalmanFilter is run per feature on the same measurements, with a model of
its own written here from the paper: predict_x is the explicit Euler step of (1)-(2),
s' = s x omega - chi (I - s s^T) v, chi' = chi^2 s^T v; F, and the input Jacobians G (velocity)
and G_w (rate) of Q = G N_v G^T + G_w N_w G_w^T + diag(q_s^2 I3, q_chi^2) dt, are complex-step
derivatives of that step (exact to rounding, and independent of dynamics.py's formulas); the
prior is built here from its definition (Alg. 2 line 9: s measured with covariance R, chi = chi0
with variance chi_std^2). Then update with h(x) = s, H = [I3 0], R = bearing_std^2 I3
(filterpy uses the Joseph form, as the batched filter does). After predict and after update the
bearing part of x is renormalised to the unit sphere, mirroring ekf.normalise_bearings.

Scenario: 6 static points 15-35 m from a downward camera (z_C > 0, within a 90 deg x 74 deg
field of view), 300 frames at 30 Hz, camera linear velocity of 1-2 m/s in a random, varying
direction (with a small vertical part), measured with N(0, N_v) noise (N_v anisotropic, of the
paper's 0.5/33 per axis on average: VELOCITY_COV_MATRIX); bearings measured as
normalise(s + N(0, (3e-3)^2 I3)). One scenario also rotates the camera (omega ~ 0.1 rad/s, with a
non-zero rate covariance in the filter).

Covariances are compared twice: absolutely (atol 1e-9) and normalised by the standard deviations,
(P_a - P_b)_ij / sqrt(P_ii P_jj), because after convergence P_chichi is ~1e-8 and an absolute
1e-9 alone would not constrain it.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from activeteleop.services.estimator import dynamics, ekf

DT = 1.0 / 30.0
N_FEATURES = 6
N_STEPS = 300
BEARING_STD = 3e-3
VELOCITY_COV = 0.5 / 33.0
#: N_v of the scenarios: the paper's 0.5/33 I3 per axis on average, but anisotropic and
#: correlated, so that no block of Q vanishes (with N_v = c I3 the s-chi block is c (s s^T s - s)
#: = 0 and a sign error there could not show)
VELOCITY_COV_MATRIX = VELOCITY_COV * np.array([[1.4, 0.3, 0.1], [0.3, 0.7, -0.2],
                                               [0.1, -0.2, 0.9]])
ATOL = 1e-9


def paper_step(x: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """x + dt (s', chi') of (1)-(2) for one feature (4,); works on complex arguments."""
    s, chi = x[:3], x[3]
    s_dot = np.cross(s, omega) - chi * (v - s * (s @ v))
    chi_dot = chi**2 * (s @ v)
    return x + dt * np.append(s_dot, chi_dot)


def complex_step_jacobian(f, at: np.ndarray, h: float = 1e-30) -> np.ndarray:
    """df/d(at) by the complex step Im f(at + i h e_j) / h: no subtraction, so exact to
    rounding for the polynomial model above."""
    columns = []
    for j in range(at.size):
        step = at.astype(complex)
        step[j] += 1j * h
        columns.append(f(step).imag / h)
    return np.column_stack(columns)


def paper_prior(bearing: np.ndarray, chi0: float, chi_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Alg. 2 line 9: the measured unit bearing with covariance R, chi0 with variance chi_std^2."""
    x0 = np.append(bearing / np.linalg.norm(bearing), chi0)
    return x0, np.diag([BEARING_STD**2] * 3 + [chi_std**2])


class BearingEKF(ExtendedKalmanFilter):
    """filterpy EKF on the paper's model (paper_step), with complex-step Jacobians."""

    def __init__(self, x0: np.ndarray, P0: np.ndarray) -> None:
        super().__init__(dim_x=dynamics.STATE_DIM, dim_z=dynamics.MEAS_DIM)
        self.x = x0.reshape(dynamics.STATE_DIM, 1).copy()
        self.P = P0.copy()
        self.v = np.zeros(3)
        self.omega = np.zeros(3)
        self.dt = DT

    def predict_x(self, u=0):
        self.x = paper_step(self.x[:, 0], self.v, self.omega, self.dt)[:, None]

    def renormalise(self) -> None:
        self.x[:3] /= np.linalg.norm(self.x[:3])

    def step_predict(self, v: np.ndarray, omega: np.ndarray, dt: float, noise: ekf.EKFNoise):
        self.v, self.omega, self.dt = v, omega, dt
        x = self.x[:, 0]
        self.F = complex_step_jacobian(lambda xx: paper_step(xx, v, omega, dt), x)
        G = complex_step_jacobian(lambda vv: paper_step(x, vv, omega, dt), v)
        G_w = complex_step_jacobian(lambda ww: paper_step(x, v, ww, dt), omega)
        q_s, q_chi = noise.process_std
        self.Q = (G @ noise.velocity_cov @ G.T + G_w @ noise.rate_cov @ G_w.T
                  + np.diag([q_s**2] * 3 + [q_chi**2]) * dt)
        self.predict()
        self.renormalise()

    def step_update(self, z: np.ndarray, noise: ekf.EKFNoise) -> None:
        self.update(
            z.reshape(dynamics.MEAS_DIM, 1),
            HJacobian=lambda x: dynamics.measurement_jacobian(),
            Hx=lambda x: dynamics.measurement(x.T).T,
            R=noise.measurement_cov(),
        )
        self.renormalise()


def make_noise(rate_cov: float = 0.0) -> ekf.EKFNoise:
    return ekf.EKFNoise(
        velocity_cov=VELOCITY_COV_MATRIX,
        rate_cov=rate_cov * np.eye(3),
        bearing_std=BEARING_STD,
    )


def initial_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """Camera-frame points 15-35 m away, inside the downward camera's field of view."""
    d = np.column_stack([rng.uniform(-0.9, 0.9, n), rng.uniform(-0.65, 0.65, n), np.ones(n)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(15.0, 35.0, n)[:, None]


def point_rate(p: np.ndarray, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Camera-frame velocity of static points: P' = P x omega - v."""
    return np.cross(p, omega) - v


def propagate_points(p: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """One RK4 step of the true point motion with (v, omega) held over the frame."""
    k1 = point_rate(p, v, omega)
    k2 = point_rate(p + 0.5 * dt * k1, v, omega)
    k3 = point_rate(p + 0.5 * dt * k2, v, omega)
    k4 = point_rate(p + dt * k3, v, omega)
    return p + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def noisy_bearings(rng: np.random.Generator, p: np.ndarray) -> np.ndarray:
    s = p / np.linalg.norm(p, axis=1, keepdims=True)
    z = s + rng.normal(0.0, BEARING_STD, s.shape)
    return z / np.linalg.norm(z, axis=1, keepdims=True)


def assert_filters_agree(x, P, refs, where: str) -> None:
    x_ref = np.stack([f.x[:, 0] for f in refs])
    P_ref = np.stack([f.P for f in refs])
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=ATOL, err_msg=f"x at {where}")
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=ATOL, err_msg=f"P at {where}")
    sd = np.sqrt(np.einsum("nii->ni", P_ref))
    np.testing.assert_allclose(
        (P - P_ref) / (sd[:, :, None] * sd[:, None, :]), 0.0, rtol=0, atol=ATOL,
        err_msg=f"normalised P at {where}",
    )


def run_both(seed: int, rotating: bool, update_probability: float = 1.0):
    """Run the batched filter and one filterpy filter per feature side by side, checking agreement
    after every predict and every update. Returns the batched (x, P) and the per-step counts of
    updated features."""
    rng = np.random.default_rng(seed)
    noise = make_noise(rate_cov=1e-4 if rotating else 0.0)
    p = initial_points(rng, N_FEATURES)
    chi0, chi_std = 1.0 / 25.0, 0.01
    z0 = noisy_bearings(rng, p)
    x, P = ekf.initial_state(z0, np.full(N_FEATURES, chi0), BEARING_STD,
                             np.full(N_FEATURES, chi_std))
    refs = [BearingEKF(*paper_prior(z0[i], chi0, chi_std)) for i in range(N_FEATURES)]
    assert_filters_agree(x, P, refs, "init")

    heading = rng.uniform(0.0, 2.0 * np.pi)
    omega_true = np.zeros(3)
    updated_counts = []
    for k in range(N_STEPS):
        # Random camera motion: speed 1-2 m/s, direction random-walking, small vertical part.
        heading += rng.normal(0.0, 0.3)
        speed = rng.uniform(1.0, 2.0)
        v_true = np.array([speed * np.cos(heading), speed * np.sin(heading), rng.normal(0.0, 0.1)])
        if rotating:
            omega_true = 0.9 * omega_true + rng.normal(0.0, 0.05, 3)
        p = propagate_points(p, v_true, omega_true, DT)
        v_meas = v_true + rng.multivariate_normal(np.zeros(3), VELOCITY_COV_MATRIX)
        omega_meas = omega_true + (rng.normal(0.0, 1e-2, 3) if rotating else 0.0)

        x, P = ekf.predict(x, P, v_meas, omega_meas, DT, noise)
        for f in refs:
            f.step_predict(v_meas, omega_meas, DT, noise)
        assert_filters_agree(x, P, refs, f"predict {k}")

        z = noisy_bearings(rng, p)
        mask = rng.random(N_FEATURES) < update_probability
        x_before, P_before = x.copy(), P.copy()
        if update_probability >= 1.0:
            x, P = ekf.update(x, P, z, noise)
        else:
            x[mask], P[mask] = ekf.update(x[mask], P[mask], z[mask], noise)
            # Features without a measurement keep their predicted estimate untouched.
            np.testing.assert_array_equal(x[~mask], x_before[~mask])
            np.testing.assert_array_equal(P[~mask], P_before[~mask])
        for i in np.flatnonzero(mask):
            refs[i].step_update(z[i], noise)
        assert_filters_agree(x, P, refs, f"update {k}")
        updated_counts.append(int(mask.sum()))
    return x, P, np.array(updated_counts), p


@pytest.mark.parametrize("seed", [0, 1])
def test_batched_ekf_matches_filterpy_translating_camera(seed):
    x, P, _, p = run_both(seed, rotating=False)
    # The comparison is not vacuous: the filters converged to the true inverse depths.
    chi_true = 1.0 / np.linalg.norm(p, axis=1)
    np.testing.assert_allclose(x[:, 3], chi_true, rtol=0.05)
    assert np.all(np.sqrt(P[:, 3, 3]) < 0.01 * 0.1)  # prior sd 0.01 shrank more than 10x


def test_batched_ekf_matches_filterpy_rotating_camera():
    x, P, _, p = run_both(2, rotating=True)
    chi_true = 1.0 / np.linalg.norm(p, axis=1)
    np.testing.assert_allclose(x[:, 3], chi_true, rtol=0.05)


def test_batched_ekf_matches_filterpy_with_masked_updates():
    """Only a random subset of features is updated at each frame (x[mask], P[mask] = update(...)),
    as feature_map does for the tracked features; the others are only predicted."""
    _, _, counts, _ = run_both(3, rotating=True, update_probability=0.6)
    assert counts.min() < N_FEATURES and counts.max() > 0  # the mask really varied
    assert 0 < counts.sum() < N_FEATURES * N_STEPS


def test_predict_and_update_do_not_modify_inputs():
    rng = np.random.default_rng(4)
    noise = make_noise(rate_cov=1e-4)
    p = initial_points(rng, N_FEATURES)
    x, P = ekf.initial_state(noisy_bearings(rng, p), 1.0 / 25.0, BEARING_STD, 0.01)
    x0, P0 = x.copy(), P.copy()
    ekf.predict(x, P, np.array([1.5, -0.5, 0.1]), np.array([0.05, 0.0, -0.02]), DT, noise)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(P, P0)
    ekf.update(x, P, noisy_bearings(rng, p), noise)
    np.testing.assert_array_equal(x, x0)
    np.testing.assert_array_equal(P, P0)


def test_process_cov_matches_per_feature_formula():
    """Q = G N_v G^T + G_w N_w G_w^T + diag(q_s^2, q_s^2, q_s^2, q_chi^2) dt with
    G = dt (-chi (I - s s^T); chi^2 s^T) and G_w = dt ([s]x; 0), built here feature by feature."""
    rng = np.random.default_rng(5)
    p = initial_points(rng, N_FEATURES)
    x = dynamics.state_from_cartesian(p)
    N_v = np.diag([0.02, 0.01, 0.03])
    N_w = np.diag([1e-4, 2e-4, 3e-4])
    noise = ekf.EKFNoise(velocity_cov=N_v, rate_cov=N_w, bearing_std=BEARING_STD,
                         process_std=(2e-5, 3e-5))
    Q = ekf.process_cov(x, noise, DT)
    for i in range(N_FEATURES):
        s, chi = x[i, :3], x[i, 3]
        G = DT * np.vstack([-chi * (np.eye(3) - np.outer(s, s)), chi**2 * s[None, :]])
        Gw = DT * np.vstack([dynamics.skew(s), np.zeros((1, 3))])
        expected = G @ N_v @ G.T + Gw @ N_w @ Gw.T + np.diag([4e-10, 4e-10, 4e-10, 9e-10]) * DT
        np.testing.assert_allclose(Q[i], expected, rtol=1e-12, atol=1e-22)


def test_the_papers_noise_model():
    """Sec. VI: N_v = 0.5 I3 (m/s)^2, a camera of constant orientation (no rate noise)."""
    noise = ekf.EKFNoise.paper(3e-3)
    np.testing.assert_array_equal(noise.velocity_cov, 0.5 * np.eye(3))
    np.testing.assert_array_equal(noise.rate_cov, np.zeros((3, 3)))
    assert noise.bearing_std == 3e-3
    np.testing.assert_allclose(noise.measurement_cov(), 9e-6 * np.eye(3))
