"""A virtual master for input devices without force feedback: a gamepad stick, a pointer drag on
the console's virtual joystick, held keys.

The device's deflection u (a vector in the unit disc) sets a point on the master's workspace,
x_u = full_deflection_m u, and a virtual spring-damper pulls the simulated stylus toward it:
F_h = K (x_u - x_m) - B x_m' on the two commanding DOFs (a stiff grip holds the other four at
rest). That F_h is the operator's force on the master model (7) with the precompensation
(10), so nothing downstream changes: F_a still acts on the stylus and bends the commanded
velocity v_s = kappa Q r_m (the pilot sees the cue turn the command; a device that can render
force is sent F_m), and Proposition 1 holds as for a hand, F_h being the port the operator
drives.

With the precompensation the stylus obeys M x'' + (D + lambda M + B) x' + (lambda D + K) x =
K x_u + F_m, so it settles on the input with the time constant (D + lambda M + B) /
(lambda D + K): 0.10 s for the default K = 500 N/m (the spring is virtual: it can be stiffer
than an arm). A cue of F_a moves the stylus by F_a / (K + lambda D) at rest, 6 mm (0.3 m/s
at kappa = 50) at the device's 3.3 N.

Dead-man: an input older than `input_timeout_s`, or an explicit release, lets the stick go: a
stiffer centring spring (`release_stiffness`, like a real stick's return spring) then takes
the stylus home with the time constant 10 ms, so v_s is zero (under 1 %) about 50 ms after the
release, well inside the console's 200 ms. The console sends a release when its page is
hidden or its socket drops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from activeteleop.services.common.checks import require_non_negative, require_positive
from activeteleop.services.operator.arm import Grip


@dataclass(frozen=True)
class VirtualMasterParams:
    """stiffness, damping: K (N/m), B (N s/m) between the input's point and the stylus on the
    commanding DOFs; grip_*: the other four. full_deflection_m: the stylus position a full
    deflection asks for (0.06 m is 3 m/s at kappa = 50). input_timeout_s: the dead-man."""

    stiffness: float = 500.0
    damping: float = 2.0
    grip_stiffness: float = 200.0
    grip_damping: float = 2.0
    full_deflection_m: float = 0.06
    input_timeout_s: float = 0.2
    release_stiffness: float = 5000.0
    release_damping: float = 2.0

    def __post_init__(self) -> None:
        require_positive(self, ("stiffness", "grip_stiffness", "full_deflection_m",
                                "input_timeout_s", "release_stiffness"))
        require_non_negative(self, ("damping", "grip_damping", "release_damping"))


def unit_disc(u: np.ndarray) -> np.ndarray:
    """u scaled back onto the unit disc if it lies outside (direction kept)."""
    norm = float(np.hypot(u[0], u[1]))
    return u / norm if norm > 1.0 else u


class VirtualMaster:
    """The Operator of an input device without force feedback (module docstring)."""

    def __init__(self, params: VirtualMasterParams | None = None) -> None:
        self.params = VirtualMasterParams() if params is None else params
        self._deflection = np.zeros(2)
        self._input_time = -math.inf
        self._released = True
        p = self.params
        self.grip = Grip(p.stiffness, p.damping, p.grip_stiffness, p.grip_damping)
        self.centring = Grip(p.release_stiffness, p.release_damping, p.grip_stiffness,
                             p.grip_damping)

    def set_input(self, t: float, deflection: np.ndarray) -> bool:
        """The device's deflection at time t (east, north; the unit disc is full deflection).
        A malformed or non-finite input is refused (False) and changes nothing."""
        u = np.asarray(deflection)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            return False
        self._deflection = unit_disc(u)
        self._input_time = t
        self._released = False
        return True

    def release(self) -> None:
        """The dead-man let go: zero deflection from now on, the centring spring."""
        self._released = True

    def held(self, t: float) -> bool:
        """The stick is held at t: an input no older than the time-out, not released."""
        return not self._released and t - self._input_time <= self.params.input_timeout_s

    def deflection(self, t: float) -> np.ndarray:
        """The deflection in force at t (zero once released or older than the time-out)."""
        return self._deflection if self.held(t) else np.zeros(2)

    def force(self, t: float, x_m: np.ndarray, xd_m: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
        """F_h (6,) at time t: the virtual spring-damper from the input's point to the stylus,
        or the centring spring once the stick is let go."""
        if not self.held(t):
            return self.centring.force(np.zeros(2), x_m, xd_m)
        return self.grip.force(self.params.full_deflection_m * self._deflection, x_m, xd_m)
