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


def integral(t: np.ndarray, y: np.ndarray) -> float:
    """Trapezoidal integral of y over t."""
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
