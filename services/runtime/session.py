"""One closed-loop teleoperation session (Alg. 1) in the lockstep runtime.

Wires the nodes of Fig. 2: operator -> master (1 kHz) -> UAV (8) -> camera and sensors ->
estimator (Alg. 1, 2) -> F_a -> master. The link is ideal (no delay), as in the paper, unless
`link` impairs it (link.py): then the master's v_s reaches the UAV, and F_a the master, through
two ImpairedLinks with that configuration (one per direction; `link.round_trip` splits a
round-trip delay). Instead of the master, an `autopilot` can fly the UAV with the law (4) as the
fully autonomous reference.
The session records, at every image, what the experiments and plots need.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from activeteleop.services.autopilot.node import AutopilotConfig, AutopilotNode
from activeteleop.services.estimator.feature_map import Reinitialisation
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode, EstimatorOutput
from activeteleop.services.master.node import MasterConfig, MasterNode
from activeteleop.services.operator.arm import Operator
from activeteleop.services.runtime.link import ImpairedLink, LinkConfig
from activeteleop.services.runtime.lockstep import LockstepRuntime
from activeteleop.services.uav_sim import camera as cam
from activeteleop.services.uav_sim.kinematics import UAV, UAVConfig


@dataclass(frozen=True)
class Rates:
    master_hz: float = 1000.0
    camera_hz: float = 30.0
    velocity_hz: float = 1000.0
    gps_hz: float = 10.0


@dataclass(frozen=True)
class SessionConfig:
    duration_s: float = 60.0
    rates: Rates = field(default_factory=Rates)
    master: MasterConfig = field(default_factory=MasterConfig)
    uav: UAVConfig = field(default_factory=UAVConfig)
    camera: cam.CameraConfig = field(default_factory=cam.CameraConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    feedback: bool = True
    autopilot: AutopilotConfig | None = None
    autopilot_initial_velocity: tuple[float, float] = (0.0, 0.0)
    link: LinkConfig | None = None


@dataclass(frozen=True)
class ReentryRecord:
    """A re-initialisation and the feature's inverse depth right after it (estimate, truth)."""

    t: float
    event: Reinitialisation
    chi_hat: float
    chi_true: float


@dataclass
class SessionRecord:
    """Per-image records: arrays with a leading axis of images."""

    t: list[float] = field(default_factory=list)
    uav_xy: list[np.ndarray] = field(default_factory=list)
    v_s: list[np.ndarray] = field(default_factory=list)
    f_a: list[np.ndarray] = field(default_factory=list)
    f_m: list[np.ndarray] = field(default_factory=list)
    r_m: list[np.ndarray] = field(default_factory=list)
    chi_true: list[np.ndarray] = field(default_factory=list)
    chi_hat: list[np.ndarray] = field(default_factory=list)
    in_view: list[np.ndarray] = field(default_factory=list)
    energy_human: list[float] = field(default_factory=list)
    energy_coupling: list[float] = field(default_factory=list)
    storage: list[float] = field(default_factory=list)
    tank_level: list[float] = field(default_factory=list)
    tank_available: list[float] = field(default_factory=list)
    reentries: list[ReentryRecord] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items() if k != "reentries"}


class TeleopSession:
    """Build with the world's features and an operator; `run` returns the record.

    Within a tick the sensors sample the state at time t first (velocity, GPS, camera and the
    estimator with it), then the control task runs the master (or the autopilot) at t and the
    UAV integrates the new command over [t, t + tick].
    """

    def __init__(
        self,
        config: SessionConfig,
        features_w: np.ndarray,
        operator: Operator,
        seed: int,
        x_m0: np.ndarray | None = None,
    ) -> None:
        self.config = config
        self.features_w = np.asarray(features_w, dtype=float)
        self.operator = operator
        rng = np.random.default_rng(seed)
        self._sensor_rng, self._camera_rng, link_rng = rng.spawn(3)
        self.command_link = self.force_link = None
        if config.link is not None and not config.link.ideal:
            up, down = link_rng.spawn(2)
            self.command_link = ImpairedLink(config.link, up)
            self.force_link = ImpairedLink(config.link, down)
        #: the largest energy the coupling had delivered minus what was available, per tick
        self.energy_violation = 0.0
        #: the lowest tank level after any tick (inf without a tank)
        self.tank_min_level = np.inf
        self.uav = UAV(config.uav, self._sensor_rng)
        self.master = MasterNode(config.master, x_m0)
        self.master.feedback_enabled = config.feedback
        self.estimator = EstimatorNode(config.estimator)
        self.autopilot = None
        if config.autopilot is not None:
            self.autopilot = AutopilotNode(config.autopilot,
                                           np.asarray(config.autopilot_initial_velocity))
        self.record = SessionRecord()
        self._f_m = np.zeros(6)
        rates = config.rates
        self.runtime = LockstepRuntime(rates.master_hz)
        self.runtime.every(rates.velocity_hz, self._velocity_tick)
        self.runtime.every(rates.gps_hz, self._gps_tick)
        self.runtime.every(rates.camera_hz, self._camera_tick)
        self.runtime.every(rates.master_hz, self._control_tick)

    # ---- tasks -----------------------------------------------------------------------------
    def _velocity_tick(self, t: float) -> None:
        self.estimator.on_velocity(t, self.uav.measure_velocity())

    def _gps_tick(self, t: float) -> None:
        self.estimator.on_gps(t, self.uav.measure_gps())

    def _camera_tick(self, t: float) -> None:
        idx, bearings = cam.observe(self.config.camera, self.uav.position, self.features_w,
                                    self._camera_rng)
        out = self.estimator.on_frame(t, idx, bearings)
        if self.force_link is None:
            self.master.receive_force(out.f_a, t)
        else:
            self.force_link.send(t, (out.f_a, t))
        if self.autopilot is not None:
            self.autopilot.receive_gradient(out.j_bar)
        self._record(t, idx, out)

    def _control_tick(self, t: float) -> None:
        dt = self.runtime.tick_s
        if self.autopilot is None:
            if self.force_link is not None:
                for f_a, stamp in self.force_link.receive(t):
                    self.master.receive_force(f_a, stamp)
            dev = self.master.device
            f_h = self.operator.force(t, dev.x, dev.xd, self.uav.xy)
            out = self.master.step(t, f_h)
            self._f_m = out.f_m
            v_cmd = out.v_s
            self._check_energy()
        else:
            v_cmd = self.autopilot.step(dt)
        if self.command_link is None:
            self.uav.command(v_cmd, t)
        else:
            self.command_link.send(t, v_cmd)
            for v in self.command_link.receive(t):
                self.uav.command(v, t)
        self.estimator.on_command(t, self.uav.setpoint)
        self.uav.step(t, dt)

    def _check_energy(self) -> None:
        tank = self.master.tank
        available = 0.0
        if tank is not None:
            available = tank.available
            self.tank_min_level = min(self.tank_min_level, tank.level)
        self.energy_violation = max(self.energy_violation,
                                    self.master.energy.coupling - available)

    # ---- recording -------------------------------------------------------------------------
    def _chi_hat(self) -> np.ndarray:
        fmap = self.estimator.map
        chi_hat = np.full(self.features_w.shape[0], np.nan)
        n = len(fmap)
        chi_hat[fmap.ids[:n]] = fmap.x[:n, 3]
        return chi_hat

    def _record(self, t: float, idx: np.ndarray, out: EstimatorOutput) -> None:
        rec = self.record
        chi_true = cam.true_inverse_depth(self.uav.position, self.features_w)
        chi_hat = self._chi_hat()
        in_view = np.zeros(self.features_w.shape[0], dtype=bool)
        in_view[idx] = True
        rec.t.append(t)
        rec.uav_xy.append(self.uav.xy.copy())
        rec.v_s.append(self.uav.velocity.copy())
        rec.f_a.append(out.f_a.copy())
        rec.f_m.append(self._f_m[:2].copy())
        rec.r_m.append(self.master.device.r[:2].copy())
        rec.chi_true.append(chi_true)
        rec.chi_hat.append(chi_hat)
        rec.in_view.append(in_view)
        rec.energy_human.append(self.master.energy.human)
        rec.energy_coupling.append(self.master.energy.coupling)
        rec.storage.append(self.master.storage())
        tank = self.master.tank
        rec.tank_level.append(np.nan if tank is None else tank.level)
        rec.tank_available.append(0.0 if tank is None else tank.available)
        for ev in out.update.reinitialised:
            fid = ev.feature_id
            rec.reentries.append(ReentryRecord(t, ev, float(chi_hat[fid]), float(chi_true[fid])))

    def run(self, on_progress: Callable[[float], None] | None = None) -> SessionRecord:
        """Run for the configured duration (once; the record keeps what was recorded)."""
        if self.runtime.now > 0.0:
            raise RuntimeError("a TeleopSession runs once; build a new one")
        self.runtime.run(self.config.duration_s, on_progress)
        return self.record
