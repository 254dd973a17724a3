"""Feature layouts of the paper's experiments; heights are uniform in [0, 15.5] m (Sec. VI)."""

from __future__ import annotations

import numpy as np

from activeteleop.protocol.paper import MAX_FEATURE_HEIGHT_M


def random_heights(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.0, MAX_FEATURE_HEIGHT_M, n)


def single_offset_feature(
    rng: np.random.Generator, min_offset: float = 20.0, max_offset: float = 40.0
) -> np.ndarray:
    """One feature at a random bearing, horizontally min..max m from the start (Fig. 3), (1, 3)."""
    angle = rng.uniform(0.0, 2.0 * np.pi)
    r = rng.uniform(min_offset, max_offset)
    return np.array([[r * np.cos(angle), r * np.sin(angle), random_heights(rng, 1)[0]]])


def feature_cluster(
    rng: np.random.Generator,
    n: int = 25,
    half_width: float = 20.0,
    centre: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """n features uniformly over a square of the given half-width around `centre` (Fig. 4)."""
    xy = rng.uniform(-half_width, half_width, (n, 2)) + np.asarray(centre, dtype=float)
    return np.column_stack([xy, random_heights(rng, n)])


def jittered_grid(
    rng: np.random.Generator, per_side: int = 15, spacing: float = 10.0, jitter: float = 3.0
) -> np.ndarray:
    """per_side^2 features on a jittered square grid centred on the origin (the 225-feature
    exploration of the paper's video)."""
    ticks = (np.arange(per_side) - 0.5 * (per_side - 1)) * spacing
    gx, gy = np.meshgrid(ticks, ticks)
    xy = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-jitter, jitter, (per_side**2, 2))
    return np.column_stack([xy, random_heights(rng, per_side**2)])
