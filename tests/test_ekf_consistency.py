"""Monte Carlo consistency of the EKF's inverse-depth estimate (NEES test).

Scenario (all runs): a downward camera at constant altitude translating with a planar world
velocity of speed 1.5 + 0.4 sin(0.5 t) m/s (1.1-1.9 m/s) and heading turning at 0.3 rad/s,
300 frames at 30 Hz (10 s), over one static point per run. The point's true inverse depth is
drawn from the filter's prior N(chi0, sigma_chi0^2) with chi0 = 1/24 m^-1, sigma_chi0 = 0.006 m^-1
(distance about 19-34 m at +-2 sigma) and its direction uniformly in a cone below the camera
(|x/z| < 0.4, |y/z| < 0.3). Velocity noise: the per-frame average of 1 kHz samples with
N(0, 0.5 I3) (m/s)^2 noise, i.e. N(0, 0.5/33 I3) per frame, which is the covariance the filter is
told. Bearings: s_meas = normalise(s + N(0, sigma^2 I3)), sigma = 3e-3 rad (camera.observe). The
filter starts from ekf.initial_state(first measured bearing, chi0, sigma, sigma_chi0).

Statistic: e_k = chi_hat_k - chi_k, NEES_k = e_k^2 / P_chichi,k per run, averaged over the M runs.
For a consistent filter M * mean NEES_k ~ chi^2(M), so mean NEES_k lies in the two-sided 95% band
chi2.ppf([0.025, 0.975], M) / M. The time average over k = 1..300 is checked against the same
band (conservative: averaging correlated steps only narrows its spread).

Observed (numpy 2.4, seeds as in the tests):
- independent runs, M = 100 (band [0.742, 1.296]): time-averaged mean NEES 0.962;
  per-step values at k = 1, 30, 100, 300: 1.236, 1.142, 0.816, 0.911.
- batched runs, M = 1000 (band [0.914, 1.090]): time-averaged mean NEES 0.966;
  per-step values at k = 1, 10, 30, 100, 200, 300: 0.947, 1.013, 0.992, 0.994, 0.944, 0.936.
- negative controls (M = 1000): filter told 1/4 of the true velocity covariance -> time-averaged
  mean NEES 2.45 (overconfident); told 4x -> 0.37 (pessimistic).
(An exploratory run of 2000 independent runs gave a time-averaged mean NEES of 0.990 and
P(NEES > 3.84) = 0.049, P(NEES > 6.63) = 0.0099, the chi^2(1) values being 0.05 and 0.01.)
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from activeteleop.protocol import frames
from activeteleop.services.estimator import ekf

DT = 1.0 / 30.0
N_STEPS = 300
BEARING_STD = 3e-3
VELOCITY_COV = 0.5 / 33.0  # 0.5 (m/s)^2 samples at 1 kHz averaged over a 1/30 s frame
CHI0 = 1.0 / 24.0
CHI0_STD = 0.006


def nees_band(m: int, confidence: float = 0.95) -> tuple[float, float]:
    alpha = 1.0 - confidence
    lo, hi = chi2.ppf([alpha / 2.0, 1.0 - alpha / 2.0], m) / m
    return float(lo), float(hi)


def camera_velocity(k: int) -> np.ndarray:
    """True (commanded) camera-frame velocity over frame k: planar, 1.1-1.9 m/s, turning."""
    t = k * DT
    speed = 1.5 + 0.4 * np.sin(0.5 * t)
    heading = 0.3 * t
    return frames.planar_velocity_in_camera(speed * np.array([np.cos(heading), np.sin(heading)]))


def filter_noise(velocity_cov: float = VELOCITY_COV) -> ekf.EKFNoise:
    return ekf.EKFNoise(
        velocity_cov=velocity_cov * np.eye(3), rate_cov=np.zeros((3, 3)), bearing_std=BEARING_STD
    )


def initial_points(rng: np.random.Generator, m: int) -> np.ndarray:
    """Camera-frame points with 1/||P|| drawn from the filter's prior, in a cone below."""
    chi = rng.normal(CHI0, CHI0_STD, m)
    d = np.column_stack([rng.uniform(-0.4, 0.4, m), rng.uniform(-0.3, 0.3, m), np.ones(m)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d / chi[:, None]


def measure(rng: np.random.Generator, p: np.ndarray) -> np.ndarray:
    s = p / np.linalg.norm(p, axis=1, keepdims=True)
    z = s + rng.normal(0.0, BEARING_STD, s.shape)
    return z / np.linalg.norm(z, axis=1, keepdims=True)


def nees_independent_runs(m: int, seed: int) -> np.ndarray:
    """Each run has its own velocity-noise realisation: measured v = true v + N(0, N_v), the true
    camera moves exactly on the commanded planar trajectory. Returns NEES (N_STEPS + 1, m)."""
    rng = np.random.default_rng(seed)
    noise = filter_noise()
    nees = np.empty((N_STEPS + 1, m))
    for run in range(m):
        p = initial_points(rng, 1)
        x, P = ekf.initial_state(measure(rng, p), CHI0, BEARING_STD, CHI0_STD)
        nees[0, run] = (x[0, 3] - 1.0 / np.linalg.norm(p)) ** 2 / P[0, 3, 3]
        for k in range(N_STEPS):
            v_true = camera_velocity(k)
            p = p - v_true * DT
            v_meas = v_true + rng.normal(0.0, np.sqrt(VELOCITY_COV), 3)
            x, P = ekf.predict(x, P, v_meas, np.zeros(3), DT, noise)
            x, P = ekf.update(x, P, measure(rng, p), noise)
            nees[k + 1, run] = (x[0, 3] - 1.0 / np.linalg.norm(p)) ** 2 / P[0, 3, 3]
    return nees


def nees_batched_runs(
    m: int, seed: int, told_velocity_cov: float = VELOCITY_COV
) -> tuple[np.ndarray, np.ndarray]:
    """All m runs in one batched filter (one "feature" per run). The measured velocity is the
    commanded one, shared by all runs, and each run's true velocity is measured - N(0, N_v), drawn
    independently per run and frame: the velocity error the filter sees is still N(0, N_v),
    independent across runs and frames and of the state. (The true camera therefore jitters
    vertically by a few cm over the 10 s.) Returns NEES (N_STEPS + 1, m) and the final inverse-depth
    errors (m,)."""
    rng = np.random.default_rng(seed)
    noise = filter_noise(told_velocity_cov)
    p = initial_points(rng, m)
    x, P = ekf.initial_state(measure(rng, p), np.full(m, CHI0), BEARING_STD, np.full(m, CHI0_STD))
    nees = np.empty((N_STEPS + 1, m))
    nees[0] = (x[:, 3] - 1.0 / np.linalg.norm(p, axis=1)) ** 2 / P[:, 3, 3]
    for k in range(N_STEPS):
        v_meas = camera_velocity(k)
        v_true = v_meas - rng.normal(0.0, np.sqrt(VELOCITY_COV), (m, 3))
        p = p - v_true * DT
        x, P = ekf.predict(x, P, v_meas, np.zeros(3), DT, noise)
        x, P = ekf.update(x, P, measure(rng, p), noise)
        nees[k + 1] = (x[:, 3] - 1.0 / np.linalg.norm(p, axis=1)) ** 2 / P[:, 3, 3]
    return nees, x[:, 3] - 1.0 / np.linalg.norm(p, axis=1)


def report(label: str, mean_nees: np.ndarray, band: tuple[float, float], checkpoints) -> str:
    cps = ", ".join(f"k={k}: {mean_nees[k]:.3f}" for k in checkpoints)
    return (f"{label}: time-averaged mean NEES {mean_nees[1:].mean():.3f}, "
            f"band [{band[0]:.3f}, {band[1]:.3f}]; {cps}")


@pytest.mark.slow
def test_inverse_depth_nees_independent_runs():
    """M = 100 fully independent runs (observed: time-averaged mean NEES 0.962 in the 95% band
    [0.742, 1.296]; per step 1.236, 1.142, 0.816, 0.911 at k = 1, 30, 100, 300)."""
    m = 100
    nees = nees_independent_runs(m, seed=0)
    mean_nees = nees.mean(axis=1)
    band = nees_band(m)
    checkpoints = [1, 30, 100, 300]
    msg = report("independent", mean_nees, band, checkpoints)
    print(msg)
    assert band[0] < mean_nees[1:].mean() < band[1], msg
    for k in checkpoints:
        assert band[0] < mean_nees[k] < band[1], msg


def test_inverse_depth_nees_batched_runs():
    """M = 1000 runs in one batched filter (observed: time-averaged mean NEES 0.966 in the 95%
    band [0.914, 1.090]; per step 0.947, 1.013, 0.992, 0.994, 0.944, 0.936 at
    k = 1, 10, 30, 100, 200, 300)."""
    m = 1000
    nees, final_error = nees_batched_runs(m, seed=0)
    mean_nees = nees.mean(axis=1)
    band = nees_band(m)
    checkpoints = [1, 10, 30, 100, 200, 300]
    msg = report("batched", mean_nees, band, checkpoints)
    print(msg, f"; final rms chi error {np.sqrt(np.mean(final_error**2)):.2e}")
    assert band[0] < mean_nees[1:].mean() < band[1], msg
    for k in checkpoints:
        assert band[0] < mean_nees[k] < band[1], msg
    # The scenario is informative: the inverse-depth error shrank far below the prior's.
    assert np.sqrt(np.mean(final_error**2)) < 0.1 * CHI0_STD


@pytest.mark.parametrize(("scale", "expect"), [(0.25, "above"), (4.0, "below")])
def test_nees_detects_mistuned_velocity_noise(scale, expect):
    """Negative control: the same test flags a filter told the wrong velocity covariance
    (observed time-averaged mean NEES 2.45 for 1/4 of N_v, 0.37 for 4 N_v)."""
    m = 1000
    nees, _ = nees_batched_runs(m, seed=0, told_velocity_cov=scale * VELOCITY_COV)
    mean_nees = nees.mean(axis=1)
    band = nees_band(m)
    avg = mean_nees[1:].mean()
    print(report(f"told {scale} N_v", mean_nees, band, [1, 100, 300]))
    if expect == "above":
        assert avg > band[1]
    else:
        assert avg < band[0]
