"""Autopilot node: integrates the planar velocity law (4) with the latest J_bar_v.

The estimator hands in J_bar_v at the camera rate; `step` advances the velocity at the control
rate. It replaces the master and the operator in the Fig. 3 reference run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from activeteleop.services.estimator.active import autopilot_acceleration


@dataclass(frozen=True)
class AutopilotConfig:
    """Gains of (4): k1 holds the speed at the initial one, k2 follows J_bar_v."""

    k1: float = 1.0
    k2: float = 0.5


class AutopilotNode:
    def __init__(self, config: AutopilotConfig, initial_velocity: np.ndarray) -> None:
        self.config = config
        self.velocity = np.asarray(initial_velocity, dtype=float).copy()
        self.speed_ref = float(np.linalg.norm(self.velocity))
        self._j_bar = np.zeros(2)

    def receive_gradient(self, j_bar: np.ndarray) -> None:
        """Hold the latest planar gradient J_bar_v (2,) of (12)."""
        j_bar = np.asarray(j_bar, dtype=float)
        if j_bar.shape == (2,) and np.all(np.isfinite(j_bar)):
            self._j_bar = j_bar

    def step(self, dt: float) -> np.ndarray:
        """Advance v by one explicit Euler step of (4); returns the new planar velocity."""
        c = self.config
        self.velocity = self.velocity + dt * autopilot_acceleration(
            self.velocity, self._j_bar, self.speed_ref, c.k1, c.k2
        )
        return self.velocity
