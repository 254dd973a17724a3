"""The formation layer of group teleoperation: the operator commands the group's velocity v_g
(the master's v_s of (11)), each vehicle flies v_i = v_g + u_i, and u_i keeps the spacing and
the vehicles apart.

Each vehicle is the kinematic UAV of (8), x_i' = v_i, so the virtual springs of the
group-teleoperation literature act through a damper: u_i = -grad_i V / b, with b the virtual
damping (N s/m) and V the formation potential

    V = k/2 sum_{i<j} |p_i - p_j - (d_i - d_j)|^2 + k_r/2 sum_{i<j} max(0, r_s - |p_i - p_j|)^2,

springs (stiffness k) towards the offsets d_i of the formation, and a repulsion (k_r) between
any two vehicles closer than r_s. V depends on the differences p_i - p_j only, so the group's
velocity does no work on it (V(p + v_g t) = V(p), exactly, also between samples), and along the
formation's own motion dV/dt = -|grad V|^2 / b <= 0: the layer only dissipates. The master's
port (r_m, F_h) sees v_g alone, so Prop. 1 and Prop. 2 carry over to the group (F_h = 0 =>
v_g -> 0, then every u_i -> 0 as V decreases to a rest point); tests/test_fleet_coupling.py
checks both along sampled trajectories.

Sampled at dt, the formation step is a gradient step of V with step dt/b; it decreases V when
dt n (k + k_r) / b < 1 (the springs' Laplacian on the complete graph has eigenvalues 0 and n;
the repulsion's Hessian is below n k_r while the vehicles stay half the separation apart),
which FormationConfig.check tests for its sample time. u_i is limited to max_correction so
that v_i stays in the UAV's envelope; the limit scales u_i down, so each vehicle's share
grad_i V^T u_i stays <= 0 and the layer still only dissipates.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class FormationConfig:
    """stiffness k (N/m), damping b (N s/m), repulsion k_r (N/m) inside separation r_s (m),
    max_correction |u_i| (m/s), and the sample time dt (s) the layer runs at."""

    stiffness: float = 0.5
    damping: float = 1.0
    repulsion: float = 4.0
    separation_m: float = 10.0
    max_correction: float = 2.0
    dt: float = 1e-3

    def check(self, vehicles: int) -> None:
        """Raise ValueError naming the field when the layer would not be passive as sampled."""
        for name in ("stiffness", "damping", "repulsion", "separation_m", "max_correction",
                     "dt"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"FormationConfig.{name} must be finite and >= 0, got {value}")
        if self.damping <= 0:
            raise ValueError("FormationConfig.damping must be > 0")
        step = self.dt * vehicles * (self.stiffness + self.repulsion) / self.damping
        if step >= 1.0:
            raise ValueError(f"FormationConfig: dt n (k + k_r) / b = {step:.3g} must be < 1 for "
                             "the sampled layer to dissipate (lower stiffness or dt, raise "
                             "damping)")


def line_abreast(vehicles: int, spacing_m: float, axis: tuple[float, float] = (0.0, 1.0)
                 ) -> np.ndarray:
    """Offsets d_i (n, 2) of vehicles side by side along `axis`, centred on the group."""
    ticks = (np.arange(vehicles) - 0.5 * (vehicles - 1)) * spacing_m
    return ticks[:, None] * np.asarray(axis, dtype=float)[None, :]


def potential(config: FormationConfig, positions: np.ndarray, offsets: np.ndarray) -> float:
    """V of the module doc for planar positions and offsets (n, 2)."""
    _, err, dist, _ = _pairs(positions, offsets)
    overlap = np.maximum(0.0, config.separation_m - dist)
    return float(0.5 * (config.stiffness * np.sum(err * err)
                        + config.repulsion * np.sum(overlap * overlap)))


def gradient(config: FormationConfig, positions: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """grad_i V (n, 2) of the module doc; the rows sum to zero."""
    diff, err, dist, incidence = _pairs(positions, offsets)
    overlap = np.maximum(0.0, config.separation_m - dist)
    unit = diff / np.maximum(dist, 1e-12)[:, None]
    pair = config.stiffness * err - (config.repulsion * overlap)[:, None] * unit
    return incidence @ pair


def corrections(config: FormationConfig, positions: np.ndarray, offsets: np.ndarray
                ) -> np.ndarray:
    """u_i = -grad_i V / b (n, 2), each limited to max_correction."""
    u = -gradient(config, positions, offsets) / config.damping
    norm = np.sqrt(np.sum(u * u, axis=1, keepdims=True))
    return u * np.minimum(1.0, config.max_correction / np.maximum(norm, 1e-300))


def group_velocities(config: FormationConfig, v_g: np.ndarray, positions: np.ndarray,
                     offsets: np.ndarray) -> np.ndarray:
    """v_i = v_g + u_i (n, 2) for the group velocity v_g (2,) commanded by the master."""
    return np.asarray(v_g, dtype=float)[None, :] + corrections(config, positions, offsets)


@lru_cache(maxsize=16)
def _pair_indices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pairs i < j of n vehicles (two index arrays) and their incidence matrix (n, pairs):
    +1 at i and -1 at j, so that grad = incidence @ (dV / d(p_i - p_j))."""
    i, j = np.triu_indices(n, k=1)
    incidence = np.zeros((n, i.size))
    incidence[i, np.arange(i.size)] = 1.0
    incidence[j, np.arange(i.size)] = -1.0
    return i, j, incidence


def _pairs(positions: np.ndarray, offsets: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pair i < j: p_i - p_j (pairs, 2), the spring's error p_i - p_j - (d_i - d_j)
    (pairs, 2), the distance |p_i - p_j| (pairs,); and the incidence matrix."""
    i, j, incidence = _pair_indices(positions.shape[0])
    diff = positions[i] - positions[j]
    err = diff - (offsets[i] - offsets[j])
    return diff, err, np.sqrt(np.sum(diff * diff, axis=1)), incidence
