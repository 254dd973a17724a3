"""The group service's node, without I/O: between one master and n vehicles on the bus.

Toward the master the group is one vehicle: it gets the master's v_g (the master runs under the
vehicle id keys.FLEET) and answers with the group's assistive force (group_force.py) and the
group centre's state. Toward each vehicle it is the master: v_i = v_g + u_i of the formation
layer (formation.py), over the vehicles whose state is fresh.

Modes (`GroupConfig.mode`): "group", every vehicle in formation about the group centre;
"follow", the operator flies the `leader` (v_leader = v_g, no correction) and the others keep
their slots about it (v_i = v_g + u_i); "hold", the operator flies the leader and the others
hold where they are (v_i = 0). The master sees what it flies: the group centre in "group",
the leader's position otherwise, and the group force is over the vehicles that move with v_g
(in "hold" the leader's alone).

Safety, beyond the vehicles' own 500 ms hover rule: a vehicle whose UavState is older than
`state_timeout_s` is commanded zero (it holds where it is: the group cannot know where it is
going) and leaves the formation and the centre until its state is back; a vehicle whose
AssistiveForce is older than `force_timeout_s` (a stopped estimator) leaves the group force,
which the others' features carry on. No command leaves without a fresh v_g (the caller sends
commands only on the master's), and every value is finite and clamped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from activeteleop.services.common.coupling import assistive_force, clamp_norm
from activeteleop.services.fleet import formation
from activeteleop.services.fleet.formation import FormationConfig
from activeteleop.services.fleet.group_force import group_gradient

MODES = ("group", "follow", "hold")


@dataclass(frozen=True)
class GroupConfig:
    """The vehicles in formation order and their offsets d_i (m), the formation layer, the
    group force's gain k (N s/m) and limit (N), the freshness time-outs (s), the vehicles'
    speed limit (m/s), and the mode with its leader (module doc; the leader defaults to the
    first vehicle)."""

    vehicles: tuple[str, ...]
    offsets: tuple[tuple[float, float], ...]
    formation: FormationConfig = FormationConfig(dt=0.005)
    gain: float = 3.0
    force_limit: float = 2.0
    state_timeout_s: float = 0.5
    force_timeout_s: float = 0.2
    max_speed: float = 5.0
    mode: str = "group"
    leader: str = ""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"GroupConfig.mode must be one of {', '.join(MODES)}, got "
                             f"{self.mode!r}")
        if self.leader and self.leader not in self.vehicles:
            raise ValueError(f"GroupConfig.leader {self.leader!r} is none of the vehicles "
                             f"{self.vehicles}")
        if len(self.vehicles) != len(self.offsets) or not self.vehicles:
            raise ValueError("GroupConfig: one offset per vehicle, and at least one vehicle "
                             f"(got {len(self.vehicles)} vehicles, {len(self.offsets)} offsets)")
        if len(set(self.vehicles)) != len(self.vehicles):
            raise ValueError(f"GroupConfig.vehicles: an id is listed twice in {self.vehicles}")
        self.formation.check(len(self.vehicles))


@dataclass
class _Vehicle:
    xy: np.ndarray
    state_t: float = -np.inf
    j_bar: np.ndarray = None  # type: ignore[assignment]
    in_view: int = 0
    force_t: float = -np.inf


class GroupNode:
    """The node of the module doc; times are the bus's stamps in seconds."""

    def __init__(self, config: GroupConfig) -> None:
        self.config = config
        self.offsets = np.asarray(config.offsets, dtype=float).reshape(-1, 2)
        self._vehicles = {v: _Vehicle(np.zeros(2), j_bar=np.zeros(2)) for v in config.vehicles}
        self.leader = config.leader or config.vehicles[0]
        self.v_g = np.zeros(2)
        #: the vehicles commanded zero at the last command (state not fresh)
        self.held: set[str] = set()
        #: J_bar_g and the features in view of the last group force
        self.j_bar = np.zeros(2)
        self.in_view = 0

    def on_state(self, vehicle: str, t: float, xy: np.ndarray) -> None:
        """A vehicle's UavState (position, world ENU) stamped t; others' and non-finite ones
        are ignored."""
        v = self._vehicles.get(vehicle)
        xy = np.asarray(xy, dtype=float)[:2]
        if v is None or not np.all(np.isfinite(xy)) or t < v.state_t:
            return
        v.xy, v.state_t = xy.copy(), t

    def on_force(self, vehicle: str, t: float, j_bar: np.ndarray, in_view: int
                 ) -> np.ndarray | None:
        """A vehicle's AssistiveForce (its J_bar_i and features in view) stamped t: the group
        force F_a (2,) to send to the master now, over the vehicles whose force is fresh at t
        (None for an unknown vehicle or a non-finite J_bar_i)."""
        v = self._vehicles.get(vehicle)
        j_bar = np.asarray(j_bar, dtype=float)
        if v is None or j_bar.shape != (2,) or not np.all(np.isfinite(j_bar)):
            return None
        v.j_bar, v.in_view, v.force_t = j_bar.copy(), max(int(in_view), 0), t
        moving = self._vehicles.values() if self.config.mode != "hold" \
            else [self._vehicles[self.leader]]
        fresh = [u for u in moving if t - u.force_t <= self.config.force_timeout_s]
        j_bars = np.array([u.j_bar for u in fresh])
        in_view = np.array([u.in_view for u in fresh])
        self.j_bar = group_gradient(j_bars, in_view)
        self.in_view = int(in_view.sum())
        return assistive_force(self.j_bar, self.v_g, self.config.gain, self.config.force_limit)

    def on_command(self, t: float, v_g: np.ndarray) -> dict[str, np.ndarray]:
        """The master's v_g stamped t: each vehicle's command v_i (2,) (module doc)."""
        v_g = np.asarray(v_g, dtype=float)
        if v_g.shape != (2,) or not np.all(np.isfinite(v_g)):
            v_g = np.zeros(2)
        self.v_g = clamp_norm(v_g, self.config.max_speed)
        fresh = self.fresh(t)
        self.held = set(self.config.vehicles) - set(fresh)
        out = {v: np.zeros(2) for v in self.held}
        mode = self.config.mode
        if mode != "group" and self.leader in fresh:
            out[self.leader] = self.v_g.copy()
        if mode == "hold":
            out.update({v: np.zeros(2) for v in fresh if v != self.leader})
        elif fresh:
            rows = [self.config.vehicles.index(v) for v in fresh]
            positions = np.array([self._vehicles[v].xy for v in fresh])
            commands = formation.group_velocities(self.config.formation, self.v_g, positions,
                                                  self.offsets[rows])
            for v, c in zip(fresh, commands, strict=True):
                if mode == "group" or v != self.leader:
                    out[v] = clamp_norm(c, self.config.max_speed)
        return out

    def fresh(self, t: float) -> list[str]:
        """The vehicles whose state is fresh at t, in formation order."""
        return [v for v in self.config.vehicles
                if t - self._vehicles[v].state_t <= self.config.state_timeout_s]

    def centre(self, t: float) -> np.ndarray | None:
        """What the master flies (2,): the mean of the fresh vehicles' positions in "group",
        the leader's position otherwise (None when that is not fresh)."""
        fresh = self.fresh(t)
        if self.config.mode != "group":
            return self._vehicles[self.leader].xy.copy() if self.leader in fresh else None
        if not fresh:
            return None
        return np.mean([self._vehicles[v].xy for v in fresh], axis=0)
