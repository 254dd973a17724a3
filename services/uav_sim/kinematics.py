"""The pre-compensated quadrotor of (8): x_s' = v_s in the horizontal plane at a fixed altitude,
with the paper's sensors (Sec. VI): GPS with N_GPS = 7.5 I3 and velocity with N_v = 0.5 I3.

(8) flies the command exactly. To test what depends on that, the UAV can instead depart from
its setpoint by a tracking error d, a first-order Gauss-Markov process per horizontal axis
(stationary standard deviation `tracking_std`, correlation time `tracking_time_s`), the model
the estimator's navigation filter assumes: x_s' = v_s + d. The default, tracking_std = 0, is (8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import paper
from activeteleop.services.common.coupling import clamp_norm


@dataclass(frozen=True)
class UAVConfig:
    """altitude (m), sensor covariances (m^2, (m/s)^2), command time-out (s), speed clamp, and
    the tracking error (m/s, s; module doc)."""

    altitude: float = paper.FLIGHT_ALTITUDE_M
    gps_cov: float = paper.GPS_COV
    velocity_cov: float = paper.VELOCITY_COV
    command_timeout_s: float = 0.5
    max_speed: float = 5.0
    tracking_std: float = 0.0
    tracking_time_s: float = 0.02


class UAV:
    """Kinematic UAV (8). Holds position; `setpoint` is the last accepted command (zero after
    the time-out) and `velocity` what it flies, the setpoint plus the tracking error."""

    def __init__(
        self,
        config: UAVConfig,
        rng: np.random.Generator,
        xy0: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.config = config
        self.rng = rng
        self.xy = np.asarray(xy0, dtype=float).copy()
        self.setpoint = np.zeros(2)
        self.velocity = np.zeros(2)
        self.tracking_error = np.zeros(2)
        self._command_time = -np.inf
        self._tracking_rng = rng.spawn(1)[0] if config.tracking_std > 0 else None

    @property
    def position(self) -> np.ndarray:
        """World position (3,) of the UAV and of the camera centre."""
        return np.array([self.xy[0], self.xy[1], self.config.altitude])

    def command(self, v_s: np.ndarray, stamp_s: float) -> None:
        """Accept a planar velocity command; non-finite commands are ignored."""
        v_s = np.asarray(v_s, dtype=float)
        if v_s.shape != (2,) or not np.all(np.isfinite(v_s)):
            return
        self.setpoint = clamp_norm(v_s, self.config.max_speed)
        self.velocity = self.setpoint + self.tracking_error
        self._command_time = stamp_s

    def step(self, t: float, dt: float) -> None:
        """Integrate (8) over dt; with no command newer than the time-out, hover."""
        if t - self._command_time > self.config.command_timeout_s and self.setpoint.any():
            self.setpoint = np.zeros(2)
            self.velocity = self.setpoint + self.tracking_error
        if self._tracking_rng is not None:
            a = np.exp(-dt / self.config.tracking_time_s)
            sigma = self.config.tracking_std * np.sqrt(1.0 - a * a)
            self.tracking_error = a * self.tracking_error + self._tracking_rng.normal(0.0, sigma, 2)
            self.velocity = self.setpoint + self.tracking_error
        self.xy = self.xy + self.velocity * dt

    def measure_gps(self) -> np.ndarray:
        """Camera position in the world with N(0, N_GPS) noise, (3,)."""
        return self.position + self.rng.normal(0.0, np.sqrt(self.config.gps_cov), 3)

    def measure_velocity(self) -> np.ndarray:
        """World velocity (3,) with N(0, N_v) noise; the true vertical velocity is zero."""
        true = np.array([self.velocity[0], self.velocity[1], 0.0])
        return true + self.rng.normal(0.0, np.sqrt(self.config.velocity_cov), 3)
