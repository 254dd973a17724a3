"""A simulated human operator on the master device.

The arm is an impedance around the intended stylus position x_int (the command the person has
in mind): F_h = K_h (x_int - x_m) - B_h xd_m on the two commanding DOFs, and a stiff grip that
holds the other four DOFs at rest. The compliance 1/K_h sets how much the arm yields to the
assistive force: at equilibrium the stylus deviates from the intention by about
F_a / (K_h + lambda D). Typical human-arm stiffness on a stylus grip is 50-500 N/m; the default
60 N/m stands for a relaxed grip that lets the cue through.

The person reacts to the cue through the acceptance alpha of `ArmParams`: they keep the speed
of their plan and let the cue turn their heading toward where the stylus points, by alpha.
The plan itself (an `Intention`) never sees the force, so the same seed gives the same planned
path with and without feedback.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from activeteleop.services.common.coupling import DOF


class Operator(Protocol):
    def force(self, t: float, x_m: np.ndarray, xd_m: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
        """The operator's force F_h (6,) on the stylus at time t."""


class Intention(Protocol):
    def velocity(self, t: float, uav_xy: np.ndarray) -> np.ndarray:
        """The planar UAV velocity (m/s) the person wants at time t."""


@dataclass(frozen=True)
class ArmParams:
    """stiffness, damping: K_h (N/m), B_h (N s/m) on the commanding DOFs; grip_*: the other four.

    acceptance: alpha in [0, 1], how far the person lets the cue turn their heading. The person
    keeps the planned speed and aims at the direction normalise((1 - alpha) d_plan + alpha
    d_stylus), d_stylus the direction the stylus currently points. alpha = 0 is a pure impedance
    toward the plan, which resists every turn; alpha = 1 follows the stylus wherever the cue
    turns it.
    """

    stiffness: float = 60.0
    damping: float = 2.0
    grip_stiffness: float = 200.0
    grip_damping: float = 2.0
    acceptance: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.acceptance <= 1.0:
            raise ValueError(f"ArmParams.acceptance must lie in [0, 1], got {self.acceptance}")


class Grip:
    """An impedance on the stylus toward a planar target: F_h = K (x_target - x_m) - B x_m' with
    (stiffness, damping) on the two commanding DOFs and (grip_stiffness, grip_damping) holding
    the other four at rest. The arm of a person (HumanArm) and the virtual master's spring
    (virtual_master.py) are both one."""

    def __init__(self, stiffness: float, damping: float, grip_stiffness: float,
                 grip_damping: float) -> None:
        self._k = np.array([stiffness] * 2 + [grip_stiffness] * (DOF - 2))
        self._b = np.array([damping] * 2 + [grip_damping] * (DOF - 2))
        self._target = np.zeros(DOF)

    def force(self, target_xy: np.ndarray, x_m: np.ndarray, xd_m: np.ndarray) -> np.ndarray:
        """F_h (6,) pulling the stylus toward target_xy (m) on the commanding DOFs."""
        self._target[:2] = target_xy
        return self._k * (self._target - x_m) - self._b * xd_m


class HumanArm:
    """Impedance model of the operator's arm holding the stylus toward the intention."""

    def __init__(self, params: ArmParams, intention: Intention, velocity_scale: float) -> None:
        self.params = params
        self.intention = intention
        self.velocity_scale = velocity_scale
        self.grip = Grip(params.stiffness, params.damping, params.grip_stiffness,
                         params.grip_damping)

    def force(self, t: float, x_m: np.ndarray, xd_m: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
        """F_h (6,) at time t for the device state (x_m, xd_m)."""
        x_int = self.intended_velocity(t, x_m, uav_xy) / self.velocity_scale
        return self.grip.force(x_int, x_m, xd_m)

    def intended_velocity(self, t: float, x_m: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
        """The planned velocity, its heading turned toward the stylus by the acceptance."""
        v_plan = self.intention.velocity(t, uav_xy)
        alpha = self.params.acceptance
        speed = float(np.linalg.norm(v_plan))
        stylus = float(np.linalg.norm(x_m[:2]))
        if alpha == 0.0 or speed < 1e-9 or stylus < 1e-12:
            return v_plan
        heading = (1.0 - alpha) * v_plan / speed + alpha * x_m[:2] / stylus
        norm = float(np.linalg.norm(heading))
        if norm < 1e-12:
            return v_plan
        return speed * heading / norm


class ReleasedMaster:
    """Nobody holds the stylus: F_h = 0 (Fig. 3 and Proposition 2)."""

    def force(self, t: float, x_m: np.ndarray, xd_m: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
        return np.zeros(DOF)


class WanderIntention:
    """Smooth seeded exploration: each axis a sum of sinusoids with random frequency and phase.

    The displacement of a zero-mean sum of sinusoids is bounded, so the person explores around
    the start point (Fig. 4: the features stay in view). The person starts from hover and
    ramps the command up linearly over `ramp_s`.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        speed: float = 1.0,
        components: int = 3,
        min_period_s: float = 15.0,
        max_period_s: float = 45.0,
        ramp_s: float = 5.0,
    ) -> None:
        self.ramp_s = ramp_s
        periods = rng.uniform(min_period_s, max_period_s, (2, components))
        self.omega = 2.0 * np.pi / periods
        self.phase = rng.uniform(0.0, 2.0 * np.pi, (2, components))
        self.amplitude = speed / np.sqrt(components)

    def velocity(self, t: float, uav_xy: np.ndarray) -> np.ndarray:
        ramp = 1.0 if self.ramp_s <= 0 else min(1.0, t / self.ramp_s)
        return ramp * self.amplitude * np.sin(self.omega * t + self.phase).sum(axis=1)


class WaypointIntention:
    """The person steers toward a sequence of waypoints at a cruise speed, watching the UAV.

    Used for the exploration experiment: the tour crosses the area several times, so features
    leave the view and come back; and, with one waypoint, for Fig. 4's approach, heading straight
    for the feature cluster (the natural plan, and the worst one for estimation: the flight runs
    along the bearings, so (3) is small). Slows down within `speed` metres of the last
    waypoint; starting from hover, the speed is ramped up linearly over `ramp_s` (0: none).
    """

    def __init__(
        self, waypoints: np.ndarray, speed: float = 3.0, switch_radius: float = 4.0,
        ramp_s: float = 0.0,
    ) -> None:
        self.waypoints = np.asarray(waypoints, dtype=float)
        self.speed = speed
        self.switch_radius = switch_radius
        self.ramp_s = ramp_s
        self.index = 0

    def velocity(self, t: float, uav_xy: np.ndarray) -> np.ndarray:
        while self.index < len(self.waypoints) - 1:
            if np.linalg.norm(self.waypoints[self.index] - uav_xy) > self.switch_radius:
                break
            self.index += 1
        delta = self.waypoints[self.index] - uav_xy
        dist = float(np.linalg.norm(delta))
        if dist < 1e-9:
            return np.zeros(2)
        ramp = 1.0 if self.ramp_s <= 0 else min(1.0, t / self.ramp_s)
        return delta / dist * ramp * min(self.speed, dist)
