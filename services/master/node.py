"""Master station node: the 1 kHz device loop with the coupling (13) and the force time-out.

Pure logic: the caller drives `step` with the time and the operator's force, and hands in the
assistive force received from the estimator with `receive_force`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from activeteleop.services.common import coupling
from activeteleop.services.common.coupling import DOF
from activeteleop.services.master.device import DeviceParams, MasterDevice, storage
from activeteleop.services.master.tank import EnergyTank, TankConfig


@dataclass(frozen=True)
class MasterConfig:
    """Master-side parameters.

    rate_hz: haptic loop rate. velocity_scale: kappa of v_s = kappa Q r_m, (m/s)/m.
    force_timeout_s: a received force older than this is dropped to zero (safety rule).
    max_speed: clamp of |v_s| (m/s); clamping keeps the direction, so F_a stays orthogonal.
    reproject: project the held F_a onto the null space of the current v_s at every haptic tick,
        so the 1 kHz coupling stays lossless while the estimator runs at the camera rate.
    tank: an energy tank at the master port (tank.py), None for none.
    """

    device: DeviceParams = field(default_factory=DeviceParams)
    rate_hz: float = 1000.0
    velocity_scale: float = 50.0
    force_timeout_s: float = 0.2
    max_speed: float = 5.0
    reproject: bool = True
    tank: TankConfig | None = None


@dataclass
class PortEnergy:
    """Port energy since the start, the integral of F^T r_m dt, trapezoidal in r_m per tick.

    r_m has units of metres (r_m ~ x_m), so these integrals are in N m s, like H_m.
    """

    human: float = 0.0
    coupling: float = 0.0


@dataclass(frozen=True)
class MasterOutput:
    v_s: np.ndarray
    r_m: np.ndarray
    f_m: np.ndarray


class MasterNode:
    """The precompensated device, the coupling (13) and the safety time-out on the force."""

    def __init__(self, config: MasterConfig, x0: np.ndarray | None = None) -> None:
        self.config = config
        self.dt = 1.0 / config.rate_hz
        self.device = MasterDevice(config.device, self.dt, x0)
        self.energy = PortEnergy()
        self._f_a = np.zeros(2)
        self._f_a_time = -np.inf
        self.feedback_enabled = True
        self.tank = None if config.tank is None else EnergyTank(config.tank)

    def receive_force(self, f_a: np.ndarray, stamp_s: float) -> None:
        """Hold the latest assistive force F_a (2,) computed at time stamp_s."""
        f_a = np.asarray(f_a, dtype=float)
        if f_a.shape != (2,) or not np.all(np.isfinite(f_a)):
            return
        if stamp_s >= self._f_a_time:
            self._f_a = coupling.clamp_norm(f_a, self.config.device.max_force)
            self._f_a_time = stamp_s

    def slave_velocity(self) -> np.ndarray:
        v = coupling.slave_velocity(self.device.r, self.config.velocity_scale)
        return coupling.clamp_norm(v, self.config.max_speed)

    def coupling_force(self, t: float) -> np.ndarray:
        """F_m = Q^T F_a (13) for the current tick; zero when the force is stale or disabled."""
        if not self.feedback_enabled or t - self._f_a_time > self.config.force_timeout_s:
            return np.zeros(DOF)
        f_a = self._f_a
        if self.config.reproject:
            f_a = coupling.null_space_projector(self.slave_velocity()) @ f_a
        return coupling.master_force(f_a)

    def step(self, t: float, f_h: np.ndarray) -> MasterOutput:
        """One haptic tick at time t with the operator force F_h (6,)."""
        f_m = self.coupling_force(t)
        r_before = self.device.r
        if self.tank is not None and np.any(f_m):
            f_m = f_m * self._tank_scale(f_m, f_h, r_before)
        dissipated = None if self.tank is None else self.device.dissipation(f_m + f_h)
        self.device.step(f_m + f_h)
        r_after = self.device.r
        r_mean = 0.5 * (r_before + r_after)
        self.energy.human += float(f_h @ r_mean) * self.dt
        delta_e = float(f_m @ r_mean) * self.dt
        self.energy.coupling += delta_e
        if self.tank is not None:
            self.tank.update(delta_e, dissipated)
        return MasterOutput(v_s=self.slave_velocity(), r_m=r_after, f_m=f_m)

    def _tank_scale(self, f_m: np.ndarray, f_h: np.ndarray, r_before: np.ndarray) -> float:
        """alpha of the tank (tank.py): the step's r_after = r_free + g (f_h + alpha f_m) is
        affine in alpha, so dE(alpha) = a alpha + b alpha^2 exactly."""
        dev = self.device
        g = dev.r_per_force
        r_unforced = dev.r_free() + g * f_h
        half_dt = 0.5 * self.dt
        return self.tank.scale(float(f_m @ (r_before + r_unforced)) * half_dt,
                               float(f_m @ (g * f_m)) * half_dt)

    def storage(self) -> float:
        """H_m of the precompensated master (N m s; see device.storage)."""
        return storage(self.config.device, self.device.r)
