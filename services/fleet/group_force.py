"""The group's assistive force: every vehicle's J_bar_v of (6) and (12), combined, projected
orthogonally to the commanded group velocity.

Vehicle i flies v_i = v_g + u_i (formation.py), so d v_i / d v_g = I and the gradient of the
group's excitation sum_i sum_k W_ik ||Omega_ik|| (3) with respect to v_g is the sum of the
vehicles' gradients with respect to their own velocities. With the weights of (6) over the
union of the features in view, W_ik = sigma^2_chi,ik / (sigma^2_ref N), N = sum_i n_i, and
J_bar_i computed by each vehicle with its own n_i (EstimatorNode.gradient),

    J_bar_g = sum_i (n_i / N) J_bar_i:

each vehicle's term is weighted by the inverse-depth variances of its own features, so the
vehicle whose estimates are least certain pulls hardest. Then (12) with v_g for v_s,

    F_a = k (I2 - v_g v_g^T / v_g^T v_g) J_bar_g^T,

so F_a^T v_g = 0 and the master's coupling is lossless as for one vehicle (Prop. 1).
"""

from __future__ import annotations

import numpy as np

from activeteleop.services.common.coupling import assistive_force


def group_gradient(j_bars: np.ndarray, features_in_view: np.ndarray) -> np.ndarray:
    """J_bar_g (2,) from the vehicles' J_bar_i (n, 2) and their features in view n_i (n,)
    (zero when no vehicle sees a feature; a non-finite J_bar_i counts as zero)."""
    j_bars = np.asarray(j_bars, dtype=float)
    counts = np.asarray(features_in_view, dtype=float)
    total = counts.sum()
    if total <= 0:
        return np.zeros(2)
    finite = np.all(np.isfinite(j_bars), axis=1)
    return (counts[finite] / total) @ j_bars[finite]


def group_assistive_force(j_bars: np.ndarray, features_in_view: np.ndarray, v_g: np.ndarray,
                          gain: float, limit: float) -> np.ndarray:
    """F_a of the module doc, clamped to |F_a| <= limit as (12) is for one vehicle."""
    return assistive_force(group_gradient(j_bars, features_in_view), v_g, gain, limit)
