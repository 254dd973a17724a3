"""The faults of a campaign and when they strike (pure: a seed gives the same campaign).

Kinds: ``kill`` (SIGKILL of one service), ``garbage`` (random and wrong-schema samples on
every key of the vehicle), ``producer`` (a second simulator told to join the stack), ``join``
(another user's process given the launcher's endpoints). The kills go through a seeded
permutation of the services, so that every service is killed once before any twice; the
other faults come once each (garbage twice in campaigns of 4 kills or more). Faults are at
least `spacing_s` apart, so that the recovery from each is measured on its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("kill", "garbage", "producer", "join")


@dataclass(frozen=True)
class Fault:
    t_s: float          # seconds after the campaign's start
    kind: str
    target: str = ""    # the service of a kill


def schedule(seed: int, duration_s: float, kills: int, services: list[str],
             warmup_s: float = 5.0, tail_s: float = 8.0, spacing_s: float = 7.0) -> list[Fault]:
    """The campaign's faults in time order; ValueError when they do not fit in duration_s."""
    if kills < 0:
        raise ValueError("kills must be >= 0")
    if kills and not services:
        raise ValueError("no service to kill")
    rng = np.random.default_rng(seed)
    targets: list[str] = []
    while len(targets) < kills:
        targets += [services[i] for i in rng.permutation(len(services))]
    kinds = [("kill", t) for t in targets[:kills]]
    kinds += [("garbage", ""), ("producer", ""), ("join", "")]
    if kills >= 4:
        kinds.append(("garbage", ""))
    order = rng.permutation(len(kinds))
    span = duration_s - warmup_s - tail_s
    needed = spacing_s * (len(kinds) - 1)
    if span < needed:
        raise ValueError(f"{len(kinds)} faults {spacing_s:g} s apart need "
                         f"{needed + warmup_s + tail_s:.0f} s; the campaign has "
                         f"{duration_s:g} s (--duration, or fewer --kills)")
    slack = span - needed
    cuts = np.sort(rng.uniform(0.0, slack, len(kinds)))
    times = warmup_s + cuts + spacing_s * np.arange(len(kinds))
    return [Fault(round(float(t), 3), *kinds[i]) for t, i in zip(times, order, strict=True)]
