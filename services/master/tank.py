"""An energy tank at the master port: the coupling (13) may only give the master what it holds.

With a delay, the F_a the master receives was made orthogonal to an old v_s, not to the
current r_m, so the coupling power F_m^T r_m is no longer zero and can put energy into the
operator's hand (the paper's Sec. IV assumes a negligible delay and points to tanks, [12],
[13]). The tank (Franken et al. style, in the master's port units: r_m is in metres, so the
energies are integrals of F^T r_m, N m s, as H_m and PortEnergy):

    T(0) = initial,
    T_{k+1} = min(maximum, T_k - dE_k + beta * D_k),

where, over one haptic tick of length dt with r_b and r_a the r_m before and after it,
dE_k = F_m^T (r_b + r_a) / 2 dt is the energy the coupling put into the master (the same
trapezoid as MasterNode.energy; negative when the coupling takes energy out, which the tank
then stores), and D_k, the integral of r^T D r / rho over the tick, is what the
precompensated master's damping dissipated (H_m' = (F_m + F_h)^T r - r^T D r / rho; computed
exactly by MasterDevice.dissipation, so the tank never counts more than was dissipated), of
which the fraction ``harvest`` is stored. Energy above ``maximum`` is discarded (so a long
passive phase cannot bank an unbounded licence to inject later).

Scaling. Before the tick the force is scaled by alpha in [0, 1]:

- alpha_ramp = (T_k - floor) / ramp, clipped to [0, 1], when the coupling would inject energy
  (dE(1) > 0): the force fades as the tank nears its floor instead of switching off;
- alpha_max, the largest alpha with dE(alpha) <= T_k - floor. The device is linear with a
  zero-order hold, so r_a is affine in the force and dE(alpha) = a alpha + b alpha^2 exactly
  (b >= 0); alpha_max is its root. So T_{k+1} >= floor at every tick, up to rounding.

alpha = min(alpha_ramp, alpha_max) when injecting, 1 otherwise. Extraction is never scaled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TankConfig:
    """Tank parameters, in the port's energy units (N m s). See the module doc."""

    initial: float = 2e-3
    maximum: float = 4e-3
    floor: float = 1e-4
    ramp: float = 5e-4
    harvest: float = 1.0

    def __post_init__(self) -> None:
        if not 0 <= self.floor <= self.initial <= self.maximum:
            raise ValueError("the tank needs 0 <= floor <= initial <= maximum, got "
                             f"{self.floor}, {self.initial}, {self.maximum}")
        if not self.ramp > 0:
            raise ValueError(f"ramp must be > 0, got {self.ramp}")
        if not 0 <= self.harvest <= 1:
            raise ValueError(f"harvest must be in [0, 1], got {self.harvest}")


def max_scale(a: float, b: float, budget: float) -> float:
    """The largest alpha in [0, 1] with a alpha + b alpha^2 <= budget (budget >= 0, b >= 0).

    The positive root of b alpha^2 + a alpha - budget, in the form that does not cancel:
    (-a + sqrt(a^2 + 4 b budget)) / (2 b) loses every digit when a > 0 and b budget << a^2
    (max_scale(1, 1e-17, 0.5) gave 0.0 instead of 0.5), so for a >= 0 it is computed as
    2 budget / (a + sqrt(a^2 + 4 b budget)), the same number times its conjugate; with b = 0
    that is budget / a. The square root is taken as hypot(a, 2 sqrt(b) sqrt(budget)), which
    neither underflows nor overflows.
    """
    if a + b <= budget:
        return 1.0
    discriminant = math.hypot(a, 2.0 * math.sqrt(b) * math.sqrt(budget))
    if a < 0.0:
        root = (discriminant - a) / (2.0 * b)
    elif budget > 0.0:
        root = 2.0 * budget / (a + discriminant)
    else:
        root = 0.0
    return max(0.0, min(1.0, root))


class EnergyTank:
    """The tank's state and its two steps: `scale` before a tick, `update` after it."""

    def __init__(self, config: TankConfig) -> None:
        self.config = config
        self.level = config.initial
        self.harvested = 0.0       # sum of harvest * D: the damping energy taken in
        self.discarded = 0.0       # above the maximum
        self.delivered = 0.0       # sum of dE: the coupling's energy into the master (signed)
        self.last_scale = 1.0

    def scale(self, a: float, b: float) -> float:
        """alpha for a tick whose coupling energy would be dE(alpha) = a alpha + b alpha^2."""
        c = self.config
        if a + b <= 0.0:
            self.last_scale = 1.0
            return 1.0
        budget = max(0.0, self.level - c.floor)
        alpha = min(max(0.0, min(1.0, budget / c.ramp)), max_scale(a, b, budget))
        self.last_scale = alpha
        return alpha

    def update(self, delta_e: float, dissipated: float) -> None:
        """After the tick: dE (coupling energy into the master) and D (damping dissipation)."""
        c = self.config
        self.delivered += delta_e
        harvest = c.harvest * max(0.0, dissipated)
        self.harvested += harvest
        level = self.level - delta_e + harvest
        overflow = max(0.0, level - c.maximum)
        self.discarded += overflow
        self.level = level - overflow

    @property
    def available(self) -> float:
        """What the tank has made available so far: its initial energy plus what it harvested
        from the damping. level = available - delivered - discarded, so a level above the
        floor means delivered <= available - floor."""
        return self.config.initial + self.harvested
