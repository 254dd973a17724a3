"""Figures of merit of the experiments (pure functions on recorded time series)."""

from __future__ import annotations

import numpy as np


def relative_chi_error(chi_hat: np.ndarray, chi_true: np.ndarray) -> np.ndarray:
    """|chi_hat - chi| / chi, elementwise (NaN where the feature is not yet in the map)."""
    return np.abs(chi_hat - chi_true) / chi_true


def convergence_time(
    t: np.ndarray, error: np.ndarray, duration: float, threshold: float = 0.05
) -> float:
    """Time after which error stays below threshold (the run's start if it always was).

    A run whose last sample is not below the threshold never converged and counts as its full
    duration.
    """
    above = ~(error < threshold)
    if not above.any():
        return float(t[0])
    last = int(np.flatnonzero(above)[-1])
    if last == len(t) - 1:
        return float(duration)
    return float(t[last + 1])


def first_passage_time(
    t: np.ndarray, error: np.ndarray, duration: float, threshold: float = 0.05
) -> float:
    """The first time the error is below threshold (the run's duration if it never is)."""
    below = np.flatnonzero(error < threshold)
    return float(t[below[0]]) if below.size else float(duration)


def integral(t: np.ndarray, y: np.ndarray, until: float | None = None) -> float:
    """Trapezoidal integral of y over t (over t <= until if given)."""
    if until is not None:
        keep = t <= until
        t, y = t[keep], y[keep]
    return float(np.trapezoid(y, t))


def chi_tot(chi_hat: np.ndarray, chi_true: np.ndarray) -> np.ndarray:
    """chi_tot(t) = sum_i (chi_i - chi_hat_i)^2 over the features (Fig. 4); rows are images."""
    return np.nansum((chi_true - chi_hat) ** 2, axis=1)


def rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Root mean square of the Euclidean errors between rows."""
    return float(np.sqrt(np.mean(np.sum((estimate - truth) ** 2, axis=1))))


def direction_quality(
    features_w: np.ndarray, uav_xy: np.ndarray, v_plane: np.ndarray, altitude: float
) -> np.ndarray:
    """Per image, the mean over the features of ||Omega_i|| / ||v||^2 = 1 - (s_i^T v / ||v||)^2,
    eq. (3) per unit speed: how well the direction of flight excites the features (1 when it is
    orthogonal to every bearing, 0 along them). A force orthogonal to v_s can change only this,
    not the speed. NaN where the UAV is still (||v|| < 1 mm/s). Rows are images."""
    position = np.column_stack([uav_xy, np.full(len(uav_xy), altitude)])
    to_feature = features_w[None, :, :] - position[:, None, :]
    s = to_feature / np.linalg.norm(to_feature, axis=2, keepdims=True)
    speed = np.linalg.norm(v_plane, axis=1)
    moving = speed > 1e-3
    heading = np.zeros((len(v_plane), 3))
    heading[moving, :2] = v_plane[moving] / speed[moving, None]
    quality = 1.0 - np.mean(np.einsum("tfi,ti->tf", s, heading) ** 2, axis=1)
    return np.where(moving, quality, np.nan)


def sign_test_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided sign test of paired samples, a against b (a win is a_i < b_i): the binomial
    probability, with no effect, of a split of wins and losses at least as uneven as the one
    seen. Ties are dropped (1.0 when every pair ties); NaN pairs are refused."""
    from scipy.stats import binomtest

    diff = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if np.isnan(diff).any():
        raise ValueError("sign_test_p: NaN in the paired samples")
    wins, losses = int(np.sum(diff < 0)), int(np.sum(diff > 0))
    if wins + losses == 0:
        return 1.0
    return float(binomtest(wins, wins + losses, 0.5).pvalue)


def bootstrap_median_ratio_ci(
    a: np.ndarray, b: np.ndarray, rng: np.random.Generator, resamples: int = 10000,
    level: float = 0.95,
) -> list[float]:
    """Percentile bootstrap interval of the median of the paired ratios a_i / b_i (seeds
    resampled with replacement)."""
    ratio = np.asarray(a, dtype=float) / np.asarray(b, dtype=float)
    if not np.isfinite(ratio).all():
        raise ValueError("bootstrap_median_ratio_ci: a ratio is not finite")
    picks = rng.integers(0, ratio.size, (resamples, ratio.size))
    medians = np.median(ratio[picks], axis=1)
    tail = 50.0 * (1.0 - level)
    return [float(v) for v in np.percentile(medians, [tail, 100.0 - tail])]

