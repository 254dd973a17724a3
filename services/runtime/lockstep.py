"""Deterministic in-process runtime with a simulated clock.

Time is an integer count of nanoseconds advanced by a fixed base tick; each periodic task runs at
the first tick at or after it is due, so a run is reproducible bit for bit and as fast as the
nodes compute. Tasks registered earlier run first within a tick.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

NS = 1_000_000_000


@dataclass
class _Task:
    period_ns: int
    next_ns: int
    fn: Callable[[float], None]


class LockstepRuntime:
    def __init__(self, tick_hz: float) -> None:
        self.tick_ns = round(NS / tick_hz)
        self.now_ns = 0
        self._tasks: list[_Task] = []

    @property
    def now(self) -> float:
        return self.now_ns / NS

    @property
    def tick_s(self) -> float:
        return self.tick_ns / NS

    def every(self, rate_hz: float, fn: Callable[[float], None], offset_s: float = 0.0) -> None:
        """Run fn(t) at rate_hz (at most once per tick), first at offset_s."""
        period = max(round(NS / rate_hz), self.tick_ns)
        self._tasks.append(_Task(period, self.now_ns + round(offset_s * NS), fn))

    def run(self, duration_s: float, on_progress: Callable[[float], None] | None = None) -> None:
        """Advance the clock by duration_s; on_progress(fraction) about every 1% of the run."""
        end = self.now_ns + round(duration_s * NS)
        ticks = max(1, (end - self.now_ns) // self.tick_ns)
        report_every = max(1, ticks // 100)
        k = 0
        tasks = self._tasks
        while self.now_ns < end:
            now = self.now_ns
            t = now / NS
            for task in tasks:
                if now >= task.next_ns:
                    task.fn(t)
                    task.next_ns += task.period_ns
            self.now_ns += self.tick_ns
            k += 1
            if on_progress is not None and k % report_every == 0:
                on_progress(min(1.0, k / ticks))
