"""An impaired link: constant delay, jitter, loss and reordering of the messages on it.

`ImpairedLink` is a pure queue (no clock, no I/O): `send(t, item)` at time t gives the item a
delivery time ``t + delay_s + jitter`` (jitter uniform in [0, jitter_s], so the delay is never
shorter than ``delay_s``; the mean one-way delay is ``delay_s + jitter_s / 2``) unless it is
lost (probability ``loss``); `receive(t)` returns what is due by t in delivery order. Without
``reorder`` a message is never delivered before one sent earlier (its delivery time is raised
to the previous one's, as on a FIFO link: jitter then bunches messages up); with it, jitter may
swap them. A seeded numpy Generator makes runs reproducible. The lockstep session puts one on
the command path (master -> UAV and estimator) and one on the force path (estimator ->
master), each with half the round-trip delay; the distributed runtime's relay uses the same
class between two Zenoh sessions.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class LinkConfig:
    """One direction of a link. delay_s, jitter_s >= 0; loss in [0, 1)."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    reorder: bool = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"delay_s must be >= 0, got {self.delay_s}")
        if not (np.isfinite(self.jitter_s) and self.jitter_s >= 0):
            raise ValueError(f"jitter_s must be >= 0, got {self.jitter_s}")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")

    @property
    def ideal(self) -> bool:
        return self.delay_s == 0 and self.jitter_s == 0 and self.loss == 0


def round_trip(delay_s: float, jitter_s: float = 0.0, loss: float = 0.0,
               reorder: bool = False) -> LinkConfig:
    """One direction of a link whose round trip is delay_s: half of it each way (jitter too)."""
    return LinkConfig(delay_s / 2.0, jitter_s / 2.0, loss, reorder)


class ImpairedLink:
    """See the module doc."""

    def __init__(self, config: LinkConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.sent = 0
        self.lost = 0
        self.delivered = 0
        self._queue: list[tuple[float, int, Any]] = []
        self._order = itertools.count()
        self._last_due = -np.inf

    def send(self, t: float, item: Any) -> None:
        c = self.config
        self.sent += 1
        if c.loss and self.rng.random() < c.loss:
            self.lost += 1
            return
        due = t + c.delay_s + (self.rng.uniform(0.0, c.jitter_s) if c.jitter_s else 0.0)
        if not c.reorder:
            due = max(due, self._last_due)
            self._last_due = due
        heapq.heappush(self._queue, (due, next(self._order), item))

    def receive(self, t: float) -> list[Any]:
        """Every item due at or before t, in delivery order."""
        out = []
        while self._queue and self._queue[0][0] <= t + 1e-12:
            out.append(heapq.heappop(self._queue)[2])
        self.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """When the next item is due, or None with nothing in flight."""
        return self._queue[0][0] if self._queue else None

    @property
    def in_flight(self) -> int:
        return len(self._queue)
