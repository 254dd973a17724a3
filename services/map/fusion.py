"""One world map from the maps of several vehicles (the fleet's map service, issue 16).

Each vehicle's estimator publishes its feature list L (Sec. V, Alg. 2) with every feature's
world-frame estimate: with the default ``world_fusion = "latest"`` that estimate already holds
everything the vehicle measured of the feature, so the merged map is re-made from the latest
map of each vehicle, never accumulated, and no vehicle's measurements are counted twice.

Two vehicles' estimates of one feature have independent errors when their navigation filters
and cameras are independent (their own GPS receivers and velocity sensors, as in the
simulator): then information fusion,

    Sigma^-1 = sum_i Sigma_i^-1,   Sigma^-1 p = sum_i Sigma_i^-1 p_i,

is the consistent, best linear fusion. When the errors may be correlated by an unknown amount
(a GPS bias common to the fleet, say), covariance intersection is consistent for every
correlation: Sigma^-1 = sum_i w_i Sigma_i^-1 with sum_i w_i = 1 and w_i >= 0, the weights
chosen per feature to minimise tr Sigma over a grid of the simplex that holds every single
input (w = e_i), so the fused trace is never larger than the best input's. Information
fusion's covariance is never larger than any input's (Loewner order).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from activeteleop.protocol import messages

Fusion = Literal["independent", "intersection"]
FUSIONS: tuple[Fusion, ...] = tuple(messages.MAP_FUSIONS)  # type: ignore[assignment]


@dataclass(frozen=True)
class VehicleMap:
    """One vehicle's world-frame map: unique feature ids (n,), positions (n, 3), covariances
    (n, 3, 3)."""

    ids: np.ndarray
    positions: np.ndarray
    covariances: np.ndarray

    def __post_init__(self) -> None:
        n = self.ids.shape[0]
        if self.ids.ndim != 1 or self.positions.shape != (n, 3) or \
                self.covariances.shape != (n, 3, 3):
            raise ValueError("a VehicleMap needs ids (n,), positions (n, 3) and covariances "
                             f"(n, 3, 3), got {self.ids.shape}, {self.positions.shape}, "
                             f"{self.covariances.shape}")
        if np.unique(self.ids).size != n:
            raise ValueError("a VehicleMap's feature ids must be unique")


@dataclass(frozen=True)
class MergedMap:
    """The fleet's map: sorted feature ids (m,), fused positions (m, 3) and covariances
    (m, 3, 3), and which vehicle contributed to each feature: contributors[k, j] is True when
    vehicles[j]'s map holds feature ids[k]."""

    ids: np.ndarray
    positions: np.ndarray
    covariances: np.ndarray
    vehicles: tuple[str, ...]
    contributors: np.ndarray

    def contributors_of(self, feature_id: int) -> tuple[str, ...]:
        return messages.contributors_of(self.ids, self.vehicles, self.contributors, feature_id)


def merge(maps: Mapping[str, VehicleMap], fusion: Fusion = "independent") -> MergedMap:
    """The merged map of the vehicles' latest maps (module doc). Vehicles are taken in sorted
    order; a feature in one map only is that map's estimate unchanged."""
    if fusion not in FUSIONS:
        raise ValueError(f"fusion must be one of {FUSIONS}, not {fusion!r}")
    vehicles = tuple(sorted(maps))
    ids = np.unique(np.concatenate([maps[v].ids for v in vehicles])).astype(np.int64) \
        if vehicles else np.zeros(0, dtype=np.int64)
    m = ids.size
    contributors = np.zeros((m, len(vehicles)), dtype=bool)
    # each vehicle's information and information mean, per feature of the merged map
    inv = np.zeros((m, len(vehicles), 3, 3))
    inv_p = np.zeros((m, len(vehicles), 3))
    for j, v in enumerate(vehicles):
        vmap = maps[v]
        rows = np.searchsorted(ids, vmap.ids)
        contributors[rows, j] = True
        inv[rows, j] = np.linalg.inv(vmap.covariances)
        inv_p[rows, j] = np.einsum("nij,nj->ni", inv[rows, j], vmap.positions)
    if fusion == "intersection" and m:
        weights = _intersection_weights(inv, contributors)
        info = np.einsum("mj,mjab->mab", weights, inv)
        eta = np.einsum("mj,mja->ma", weights, inv_p)
    else:
        info, eta = inv.sum(axis=1), inv_p.sum(axis=1)
    covariances = np.linalg.inv(info) if m else np.zeros((0, 3, 3))
    # the inverse of a symmetric matrix is symmetric only to rounding
    covariances = 0.5 * (covariances + covariances.transpose(0, 2, 1))
    positions = np.einsum("nij,nj->ni", covariances, eta)
    return MergedMap(ids, positions, covariances, vehicles, contributors)


def _intersection_weights(inv: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Covariance intersection weights (m, vehicles): per feature, the point of a grid of the
    simplex over the vehicles holding it (present (m, vehicles)) that minimises the trace of
    the fused covariance; inv (m, vehicles, 3, 3) the vehicles' information."""
    m, n = present.shape
    grid = simplex_grid(n, resolution=20 if n <= 3 else 10 if n <= 5 else 1)
    weights = grid[None, :, :] * present[:, None, :]
    total = weights.sum(axis=2, keepdims=True)
    usable = total[..., 0] > 0
    weights = np.divide(weights, total, out=np.zeros_like(weights), where=total > 0)
    info = np.einsum("mcj,mjab->mcab", weights, inv)
    info[~usable] = np.eye(3)
    trace = np.trace(np.linalg.inv(info), axis1=2, axis2=3)
    trace[~usable] = np.inf
    return weights[np.arange(m), np.argmin(trace, axis=1)]


def simplex_grid(n: int, resolution: int) -> np.ndarray:
    """Every weight vector (k, n) with entries in multiples of 1/resolution summing to 1 (with
    resolution 1: the n vertices), and the uniform weights."""
    if n == 0:
        return np.zeros((0, 0))
    grid = np.array(list(_compositions(resolution, n)), dtype=float) / resolution
    return np.vstack([grid, np.full((1, n), 1.0 / n)])


def _compositions(total: int, parts: int) -> Iterator[tuple[int, ...]]:
    if parts == 1:
        yield (total,)
        return
    for first in range(total + 1):
        for rest in _compositions(total - first, parts - 1):
            yield (first, *rest)
