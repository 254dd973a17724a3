"""The master station's coupling for an external haptic master (the device contract of
docs/operator.md): the device is measured, not simulated.

The device's own driver runs its servo loop at 1 kHz beside the vendor SDK: the precompensation
(10) (tau = -lambda (M x' + D x), device.precompensation_torque) and the rendering of the latest
F_m. It publishes each sample as a DeviceState (x_m, x_m', the dead-man, the force it rendered).
For each sample this node computes r_m = rho x' + lambda rho x (10), v_s = kappa Q r_m (11) and
the force to render, F_m = Q^T P(v_s) F_a (13) with the same time-out and re-projection as
MasterNode, and the master service sends it straight back as a DeviceForce: one loopback hop
between the sample and its force, not a simulated device.

Safety: a sample older than ``state_timeout_s`` (the driver stopped) or a released dead-man
means v_s = 0 and F_m = 0 (no force on a hand that has let go).

Energy: the port energy is integrated from what the driver reports it rendered,
F_rendered^T r_m over the interval between samples (trapezoidal in r_m). A tank, if configured,
is charged with those measured flows and never harvests (the device's damping is not measured:
the conservative choice), and scales the force before it is sent by its own estimate of the
next interval's energy, F_m^T r_m times the interval between the last two samples.
"""

from __future__ import annotations

import math

import numpy as np

from activeteleop.services.common.coupling import DOF
from activeteleop.services.master.device import DeviceParams, precompensated_r
from activeteleop.services.master.node import MasterConfig, MasterNode, MasterOutput


class MeasuredDevice:
    """The last measured state of an external master (the interface MasterNode reads)."""

    def __init__(self, params: DeviceParams) -> None:
        self.params = params
        self.x = np.zeros(DOF)
        self.xd = np.zeros(DOF)

    @property
    def r(self) -> np.ndarray:
        return precompensated_r(self.params, self.x, self.xd)


class ExternalMasterNode(MasterNode):
    """MasterNode's coupling, time-out and tank on a measured device (module docstring)."""

    def __init__(self, config: MasterConfig, state_timeout_s: float = 0.05) -> None:
        super().__init__(config)
        if not state_timeout_s > 0:
            raise ValueError(f"state_timeout_s must be > 0, got {state_timeout_s}")
        self.state_timeout_s = state_timeout_s
        self.device = MeasuredDevice(config.device)
        self.deadman = False
        self._sample_time = -math.inf
        self._interval = 0.0
        self._r_last = np.zeros(DOF)
        self._f_rendered_last = np.zeros(DOF)
        self.samples = 0

    def engaged(self, t: float) -> bool:
        """A fresh sample with the dead-man held."""
        return self.deadman and t - self._sample_time <= self.state_timeout_s

    def slave_velocity(self, t: float | None = None) -> np.ndarray:
        """v_s of (11) from the last sample; zero when not engaged at t (None: the sample's
        own time)."""
        if not self.engaged(self._sample_time if t is None else t):
            return np.zeros(2)
        return super().slave_velocity()

    def measure(self, t: float, x_m: np.ndarray, xd_m: np.ndarray, deadman: bool,
                f_rendered: np.ndarray) -> MasterOutput:
        """One DeviceState received at local time t; returns v_s, r_m and the F_m to send.
        A sample with a wrong shape or a non-finite number is refused (ValueError)."""
        x_m, xd_m, f_rendered = (np.asarray(a) for a in (x_m, xd_m, f_rendered))
        for name, a in (("x_m", x_m), ("x_m_dot", xd_m), ("f_m_rendered", f_rendered)):
            if a.shape != (DOF,) or not np.all(np.isfinite(a)):
                raise ValueError(f"DeviceState.{name} must hold {DOF} finite values")
        r_before = self._r_last
        self.device.x, self.device.xd = x_m, xd_m
        self.deadman = bool(deadman)
        r_after = self.device.r
        if self.samples:
            self._interval = max(0.0, t - self._sample_time)
            r_mean = 0.5 * (r_before + r_after)
            delta_e = float(self._f_rendered_last @ r_mean) * self._interval
            self.energy.coupling += delta_e
            if self.tank is not None:
                self.tank.update(delta_e, 0.0)
        self._sample_time = t
        self._r_last = r_after
        self._f_rendered_last = f_rendered
        self.samples += 1
        f_m = self.coupling_force(t)
        if self.tank is not None and np.any(f_m):
            f_m = f_m * self.tank.scale(float(f_m @ r_after) * self._interval, 0.0)
        return MasterOutput(v_s=self.slave_velocity(), r_m=r_after, f_m=f_m)

    def coupling_force(self, t: float) -> np.ndarray:
        if not self.engaged(t):
            return np.zeros(DOF)
        return super().coupling_force(t)

    def step(self, t: float, f_h: np.ndarray) -> MasterOutput:
        raise TypeError("an external master is measured (measure), not stepped")

