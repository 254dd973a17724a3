"""Group teleoperation in the lockstep runtime: one operator and master, n camera UAVs, each
with its own sensors and estimator (Alg. 1, 2), a formation layer and one merged map.

Wiring, per tick: the master (1 kHz) gives the group velocity v_g = kappa Q r_m (11); the
formation layer gives each UAV v_i = v_g + u_i (formation.py) and the UAVs integrate (8). At
every image each vehicle's estimator updates its map and its J_bar_i (6, 12); the group force
F_a of group_force.py goes to the master. Every `map_period_s` the vehicles' world maps are
merged (services/map/fusion.py) and the coverage recorded: the share of the world's features
in the merged map with a relative error |p_hat - p| / (altitude - z) below a threshold (the
error over the feature's depth below the flight plane).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from activeteleop.services.estimator.node import EstimatorNode
from activeteleop.services.fleet import formation
from activeteleop.services.fleet.formation import FormationConfig
from activeteleop.services.fleet.group_force import group_assistive_force
from activeteleop.services.map.fusion import Fusion, MergedMap, VehicleMap, merge
from activeteleop.services.master.node import MasterNode
from activeteleop.services.operator.arm import Operator
from activeteleop.services.runtime.lockstep import LockstepRuntime
from activeteleop.services.runtime.session import SessionConfig
from activeteleop.services.uav_sim import camera as cam
from activeteleop.services.uav_sim.kinematics import UAV


@dataclass(frozen=True)
class FleetConfig:
    """The single-vehicle session's settings (rates, master, UAV, camera, estimator) for every
    vehicle, the formation's offsets d_i (n, 2) about the group's start `centre0` (or the
    vehicles' own start positions `start_xy`, out of formation), the layer's gains, how the
    maps merge, how often, the coverage threshold, and when the cameras start (the sensors
    and navigation filters run from 0; images, estimation and the force from
    `camera_start_s`)."""

    session: SessionConfig
    offsets: tuple[tuple[float, float], ...]
    formation: FormationConfig = field(default_factory=FormationConfig)
    centre0: tuple[float, float] = (0.0, 0.0)
    start_xy: tuple[tuple[float, float], ...] | None = None
    fusion: Fusion = "independent"
    map_period_s: float = 1.0
    mapped_relative_error: float = 0.05
    camera_start_s: float = 0.0
    #: check the layer's dissipation at every tick (FleetSession.formation_violation; tests)
    check_dissipation: bool = False

    @property
    def vehicles(self) -> int:
        return len(self.offsets)

    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(f"uav{i + 1}" for i in range(self.vehicles))


@dataclass
class FleetRecord:
    """Per merged map: time, coverage, RMSE; per image: the vehicles' positions (n, 2), v_g,
    F_a and the formation potential V."""

    map_t: list[float] = field(default_factory=list)
    coverage: list[float] = field(default_factory=list)
    map_rmse_m: list[float] = field(default_factory=list)
    vehicles_xy: list[np.ndarray] = field(default_factory=list)
    v_g: list[np.ndarray] = field(default_factory=list)
    f_a: list[np.ndarray] = field(default_factory=list)
    formation_energy: list[float] = field(default_factory=list)


def relative_errors(merged: MergedMap, features_w: np.ndarray, altitude: float) -> np.ndarray:
    """|p_hat - p| / (altitude - z) of the merged map's features (m,)."""
    truth = features_w[merged.ids]
    depth = np.maximum(altitude - truth[:, 2], 1e-6)
    return np.linalg.norm(merged.positions - truth, axis=1) / depth


class FleetSession:
    """Build with the world's features and the operator; `run` returns the record and
    `merged_map()` the final map. Within a tick, as TeleopSession: the sensors sample at t, the
    master and the formation layer command, the UAVs integrate over [t, t + tick]."""

    def __init__(self, config: FleetConfig, features_w: np.ndarray, operator: Operator,
                 seed: int, x_m0: np.ndarray | None = None) -> None:
        config.formation.check(config.vehicles)
        self.config = config
        self.features_w = np.asarray(features_w, dtype=float)
        self.operator = operator
        self.offsets = np.asarray(config.offsets, dtype=float).reshape(-1, 2)
        s = config.session
        rngs = np.random.default_rng(seed).spawn(2 * config.vehicles)
        start = np.asarray(config.centre0) + self.offsets if config.start_xy is None \
            else np.asarray(config.start_xy, dtype=float).reshape(self.offsets.shape)
        self.uavs = [UAV(s.uav, rngs[2 * i], tuple(start[i])) for i in range(config.vehicles)]
        self._camera_rngs = rngs[1::2]
        self.estimators = [EstimatorNode(s.estimator) for _ in range(config.vehicles)]
        self.master = MasterNode(s.master, x_m0)
        self.master.feedback_enabled = s.feedback
        self.record = FleetRecord()
        #: with config.check_dissipation, the largest increase of the formation potential V
        #: over one tick (0: dissipative)
        self.formation_violation = 0.0
        #: the largest |F_a^T v_g| at an image (0: orthogonal, (12))
        self.orthogonality_violation = 0.0
        self._v_g = np.zeros(2)
        self._energy = formation.potential(config.formation, self.positions, self.offsets)
        self.runtime = LockstepRuntime(s.rates.master_hz)
        self.runtime.every(s.rates.velocity_hz, self._velocity_tick)
        self.runtime.every(s.rates.gps_hz, self._gps_tick)
        self.runtime.every(s.rates.camera_hz, self._camera_tick)
        self.runtime.every(1.0 / config.map_period_s, self._map_tick)
        self.runtime.every(s.rates.master_hz, self._control_tick)

    @property
    def positions(self) -> np.ndarray:
        return np.array([u.xy for u in self.uavs])

    def _velocity_tick(self, t: float) -> None:
        for uav, est in zip(self.uavs, self.estimators, strict=True):
            est.on_velocity(t, uav.measure_velocity())

    def _gps_tick(self, t: float) -> None:
        for uav, est in zip(self.uavs, self.estimators, strict=True):
            est.on_gps(t, uav.measure_gps())

    def _camera_tick(self, t: float) -> None:
        if t < self.config.camera_start_s:
            return
        j_bars = np.zeros((len(self.uavs), 2))
        in_view = np.zeros(len(self.uavs))
        for i, (uav, est) in enumerate(zip(self.uavs, self.estimators, strict=True)):
            idx, bearings = cam.observe(self.config.session.camera, uav.position,
                                        self.features_w, self._camera_rngs[i])
            out = est.on_frame(t, idx, bearings)
            j_bars[i] = out.j_bar
            in_view[i] = idx.size
        est = self.config.session.estimator
        f_a = group_assistive_force(j_bars, in_view, self._v_g, est.gain * est.force_scale,
                                    est.force_limit)
        self.orthogonality_violation = max(self.orthogonality_violation,
                                           abs(float(f_a @ self._v_g)))
        self.master.receive_force(f_a, t)
        rec = self.record
        positions = self.positions
        rec.vehicles_xy.append(positions)
        rec.v_g.append(self._v_g.copy())
        rec.f_a.append(f_a)
        rec.formation_energy.append(formation.potential(self.config.formation, positions,
                                                        self.offsets))

    def _map_tick(self, t: float) -> None:
        merged = self.merged_map()
        rec = self.record
        rec.map_t.append(t)
        if merged.ids.size == 0:
            rec.coverage.append(0.0)
            rec.map_rmse_m.append(float("nan"))
            return
        err = relative_errors(merged, self.features_w, self.config.session.uav.altitude)
        rec.coverage.append(float(np.count_nonzero(err < self.config.mapped_relative_error))
                            / self.features_w.shape[0])
        e = merged.positions - self.features_w[merged.ids]
        rec.map_rmse_m.append(float(np.sqrt(np.mean(np.sum(e**2, axis=1)))))

    def _control_tick(self, t: float) -> None:
        dt = self.runtime.tick_s
        dev = self.master.device
        positions = self.positions
        out = self.master.step(t, self.operator.force(t, dev.x, dev.xd, positions.mean(axis=0)))
        self._v_g = out.v_s
        cfg = self.config.formation
        v = formation.group_velocities(cfg, out.v_s, positions, self.offsets)
        for uav, est, v_i in zip(self.uavs, self.estimators, v, strict=True):
            uav.command(v_i, t)
            est.on_command(t, uav.setpoint)
            uav.step(t, dt)
        if self.config.check_dissipation:
            energy = formation.potential(cfg, self.positions, self.offsets)
            self.formation_violation = max(self.formation_violation, energy - self._energy)
            self._energy = energy

    def vehicle_maps(self) -> dict[str, VehicleMap]:
        return {vid: VehicleMap(*est.map.world_estimate())
                for vid, est in zip(self.config.vehicle_ids(), self.estimators, strict=True)}

    def merged_map(self) -> MergedMap:
        return merge(self.vehicle_maps(), self.config.fusion)

    def run(self, on_progress: Callable[[float], None] | None = None) -> FleetRecord:
        """Run for the session's duration (once)."""
        if self.runtime.now > 0.0:
            raise RuntimeError("a FleetSession runs once; build a new one")
        self.runtime.run(self.config.session.duration_s, on_progress)
        return self.record
