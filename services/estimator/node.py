"""Estimator node: Alg. 1 on the UAV side. Feeds images into the feature list L (Alg. 2) and
computes the assistive force F_a (12) from the features in view.

Inputs arrive through `on_velocity` (velocity telemetry, world frame), `on_gps`, `on_command`
(the slave velocity v_s = kappa Q r_m received from the master) and `on_frame` (bearings of one
image). With `velocity_input = "navigation"` (the default) the navigation filter
(navigation.py) fuses the three into the camera's position and velocity: the EKF predicts with
its velocity averaged over the image interval, with that velocity's covariance as input noise,
and the map takes the camera position from it. With `"measured"` (the paper's set-up) the EKF
predicts with the velocity samples averaged over the image interval, input covariance
N_v / (number of samples), and the camera position is the last GPS fix dead-reckoned with the
measured velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from activeteleop.protocol import frames, paper
from activeteleop.services.common.coupling import assistive_force
from activeteleop.services.estimator import active, ekf
from activeteleop.services.estimator.feature_map import (
    FeatureMap,
    MapConfig,
    MapUpdate,
    reference_chi_variance,
)
from activeteleop.services.estimator.navigation import (
    DeadReckoning,
    NavigationConfig,
    NavigationFilter,
)


@dataclass(frozen=True)
class EstimatorConfig:
    """gain: the paper's k of (12), dimensionless (+1 toward faster convergence, -1 away).
    force_scale: N s/m, turns k J_bar_v (m/s) into a force, F_a = k force_scale A J_bar_v.
    weight_reference_var: W_i = Var(chi_i) / (this * n) over the n features in view: the
    "average gradient" of (6) weighted by the inverse-depth variances, dimensionless (about 1/n
    for new features), so k keeps one meaning whatever the number of features. None (default)
    takes the initial variance of a feature straight below the camera (map.reference).
    force_limit: |F_a| clamp (N), the master device's peak force.
    velocity_input: "navigation" (the navigation filter's velocity and position) or "measured"
    (the averaged velocity samples and the dead-reckoned GPS fix, the paper's).
    navigation: the filter's tracking model; its sensor noises are velocity_cov and gps_cov."""

    bearing_std: float = 3e-3
    velocity_cov: float = paper.VELOCITY_COV
    gps_cov: float = paper.GPS_COV
    gain: float = 1.0
    force_scale: float = 75.0
    weight_reference_var: float | None = None
    force_limit: float = 3.3
    map: MapConfig = field(default_factory=MapConfig)
    velocity_input: Literal["navigation", "measured"] = "navigation"
    navigation: NavigationConfig = field(default_factory=NavigationConfig)

    def __post_init__(self) -> None:
        if self.velocity_input not in ("navigation", "measured"):
            raise ValueError("EstimatorConfig.velocity_input must be 'navigation' or 'measured', "
                             f"not {self.velocity_input!r}")


@dataclass(frozen=True)
class EstimatorOutput:
    f_a: np.ndarray
    j_bar: np.ndarray
    update: MapUpdate
    visible_ids: np.ndarray


class EstimatorNode:
    """Alg. 1 on the UAV side: the feature list L, its EKFs and the assistive force."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self.noise = ekf.EKFNoise(
            velocity_cov=config.velocity_cov * np.eye(3),
            rate_cov=np.zeros((3, 3)),
            bearing_std=config.bearing_std,
        )
        self.map = FeatureMap(config.map, self.noise)
        self.weight_reference_var = (
            reference_chi_variance(config.map)
            if config.weight_reference_var is None
            else config.weight_reference_var
        )
        self._navigating = config.velocity_input == "navigation"
        self.navigation = NavigationFilter(replace(
            config.navigation, velocity_cov=config.velocity_cov, gps_cov=config.gps_cov))
        self.dead_reckoning = DeadReckoning(config.velocity_cov, config.gps_cov)
        self._v_sum = np.zeros(3)
        self._v_var_sum = np.zeros(2)
        self._v_count = 0
        self._v_last = np.zeros(3)
        self._frame_time: float | None = None
        self.v_s = np.zeros(2)
        self._resuming = False
        #: (T, its covariance, ids) of the relocation after a resume, None if it was not made
        self.relocation: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    #: The version of `checkpoint`'s arrays.
    CHECKPOINT_FORMAT = 1

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The map and the navigation filter as arrays (copies), for `resume` in a restarted
        estimator (services/estimator/checkpoint.py writes them)."""
        out = {f"map.{k}": v for k, v in self.map.state().items()}
        out.update({f"nav.{k}": v for k, v in self.navigation.state().items()})
        out["format"] = np.array(self.CHECKPOINT_FORMAT)
        out["v_s"] = self.v_s.copy()
        return out

    def resume(self, state: dict[str, np.ndarray]) -> None:
        """Continue from a checkpoint: its map (every feature lost, re-acquired by id as it
        comes into view: FeatureMap.restore) and its navigation filter (NavigationFilter.resume).
        ValueError for a checkpoint of another format or one that does not fit together."""
        if int(state.get("format", -1)) != self.CHECKPOINT_FORMAT:
            raise ValueError(f"checkpoint format {state.get('format')}, not "
                             f"{self.CHECKPOINT_FORMAT}")
        navigation = NavigationFilter(self.navigation.config)
        navigation.resume({k[4:]: v for k, v in state.items() if k.startswith("nav.")})
        self.map.restore({k[4:]: v for k, v in state.items() if k.startswith("map.")})
        if self._navigating:
            self.navigation = navigation
        self.v_s = np.asarray(state["v_s"], dtype=float).copy()
        self._frame_time = None
        self._resuming = True

    def _relocate(self, feature_ids: np.ndarray, bearings: np.ndarray) -> None:
        """The first image after `resume`: the camera's displacement since the checkpoint from
        the bearings of the features it tracked then (FeatureMap.relocate), and the navigation
        filter moved by it (NavigationFilter.relocate)."""
        found = self.map.relocate(feature_ids, bearings)
        self.relocation = found
        if found is None or not self._navigating:
            return
        T, cov_T, _ = found
        Rw = frames.R_WORLD_FROM_CAMERA
        self.navigation.relocate(-(Rw @ T), Rw @ cov_T @ Rw.T)

    def on_velocity(self, t: float, v_world: np.ndarray) -> None:
        """A velocity telemetry sample (world frame); non-finite samples are dropped."""
        v_world = np.asarray(v_world, dtype=float)
        if v_world.shape != (3,) or not np.all(np.isfinite(v_world)):
            return
        if self._navigating:
            self.navigation.velocity(t, v_world)
            v_world, var_h, var_z = self.navigation.velocity_estimate()
            self._v_var_sum += (var_h, var_z)
        else:
            self.dead_reckoning.velocity(t, v_world)
        self._v_sum += v_world
        self._v_count += 1
        self._v_last = v_world

    def on_gps(self, t: float, position: np.ndarray) -> None:
        """A GPS fix of the camera position (world frame); non-finite fixes are dropped."""
        position = np.asarray(position, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            return
        (self.navigation if self._navigating else self.dead_reckoning).gps(t, position)

    def on_command(self, t: float, v_s: np.ndarray) -> None:
        """The slave velocity v_s = kappa Q r_m commanded by the master (for (5) and (12))."""
        v_s = np.asarray(v_s, dtype=float)
        if v_s.shape == (2,) and np.all(np.isfinite(v_s)):
            self.v_s = v_s
            if self._navigating:
                self.navigation.command(t, v_s)

    def camera_position(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera position and its covariance: the navigation filter's, or with
        velocity_input "measured" the last GPS fix dead-reckoned with the measured velocity."""
        if self._navigating:
            position, position_cov, _, _ = self.navigation.estimate()
            return position, position_cov
        return self.dead_reckoning.estimate()

    def on_frame(self, t: float, feature_ids: np.ndarray, bearings: np.ndarray) -> EstimatorOutput:
        """Alg. 1 for one image: update L, then F_a from the features in view."""
        v_world, v_cov = self._frame_velocity(t)
        dt = 0.0 if self._frame_time is None else t - self._frame_time
        self._frame_time = t

        v_cam = frames.world_to_camera(v_world)
        R = frames.R_CAMERA_FROM_WORLD
        v_cov = R @ v_cov @ R.T
        if self._resuming:
            self._resuming = False
            self._relocate(np.asarray(feature_ids), bearings)
            dt = 0.0                    # the relocated states are of this image already
        position, position_cov = self.camera_position()
        report = self.map.update(
            feature_ids, bearings, v_cam, np.zeros(3), dt, v_cov, position, position_cov
        )
        j_bar = self.gradient(np.asarray(feature_ids))
        gain = self.config.gain * self.config.force_scale
        f_a = assistive_force(j_bar, self.v_s, gain, self.config.force_limit)
        return EstimatorOutput(f_a=f_a, j_bar=j_bar, update=report,
                               visible_ids=np.asarray(feature_ids))

    def _frame_velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The EKF's input over the image interval: the mean of the samples (measured or
        navigation velocities) since the previous image, with its covariance, and restart.
        With no sample in the interval: the last measured sample at full N_v, or the
        navigation filter predicted to t (its variance grows without measurements)."""
        n = self._v_count
        if self._navigating:
            if n:
                var_h, var_z = self._v_var_sum / n
            else:
                self.navigation.predict(t)
                self._v_last, var_h, var_z = self.navigation.velocity_estimate()
            v_cov = np.diag([var_h, var_h, var_z])
        else:
            v_cov = np.eye(3) * (self.config.velocity_cov / max(n, 1))
        v_world = self._v_sum / n if n else self._v_last
        self._v_sum[:] = 0.0
        self._v_var_sum[:] = 0.0
        self._v_count = 0
        return v_world, v_cov

    def gradient(self, visible_ids: np.ndarray) -> np.ndarray:
        """J_bar_v of (12) from the estimated bearings of the features in view, weights (6)."""
        if visible_ids.size == 0:
            return np.zeros(2)
        x, P = self.map.camera_estimate(visible_ids)
        weights = P[:, 3, 3] / (self.weight_reference_var * visible_ids.size)
        return active.planar_gradient(x[:, :3], self.v_s, weights)
