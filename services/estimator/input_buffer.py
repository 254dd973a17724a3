"""Putting the estimator's inputs back in stamp order, whatever order they arrive in.

Velocity samples, GPS fixes and Bearings frames come on three keys, and nothing orders one key
against another on arrival: under load (a replay at 4x, a busy machine) a frame can overtake the
velocity samples stamped before it. Alg. 1 must see, before the frame stamped T, every sample
stamped at or before T (the velocity averaged per image is the one measured up to that image),
as the lockstep runtime and the offline replay feed it.

`InputBuffer` keeps both until a frame can be released: once a velocity sample stamped after T
has arrived (the telemetry is published in stamp order on one key, so every sample up to T is
in, and the GPS fix of T, published in the same tick, too), or ``max_wait_s`` after the frame
arrived (a telemetry stream that stopped must not stall the estimator; such frames are counted
in ``timed_out``). Frames are released in stamp order, samples too (velocity before GPS at
equal stamps); one stamped at or before an
already released frame is skipped (``skipped``). No I/O, no locking: the service holds its lock.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Most samples kept waiting for a frame (a stalled camera): the oldest go first.
MAX_SAMPLES = 20000
#: Samples with equal stamps are fed velocity first, then GPS (the lockstep tick's order, and
#: the offline replay's).
_RANK = {"v": 0, "gps": 1}


@dataclass(order=True)
class _Frame:
    stamp_ns: int
    n: int
    arrival_s: float = field(compare=False)
    message: Any = field(compare=False)


@dataclass
class Release:
    """A frame ready for on_frame, with the samples to feed before it, in stamp order."""

    stamp_ns: int
    message: Any
    samples: list[tuple[int, str, np.ndarray]]   # (stamp_ns, "v" or "gps", value)
    timed_out: bool


class InputBuffer:
    """Samples and frames in, frames with their samples out, in stamp order (see module doc)."""

    def __init__(self, max_wait_s: float = 0.05, max_samples: int = MAX_SAMPLES) -> None:
        if not max_wait_s >= 0:
            raise ValueError("max_wait_s must be >= 0")
        self.max_wait_s = float(max_wait_s)
        self.max_samples = int(max_samples)
        self.newest_velocity_ns = -1
        self.last_released_ns = -1
        self.timed_out = 0
        self.skipped = 0
        self.dropped_samples = 0
        self.late_samples = 0
        self.late_by_kind: dict[str, int] = {}
        self._samples: list[tuple[int, int, int, str, np.ndarray]] = []
        self._frames: list[_Frame] = []
        self._order = itertools.count()

    def add_sample(self, kind: str, stamp_ns: int, value: np.ndarray) -> None:
        """A velocity ("v") or GPS ("gps") sample. One stamped at or before a released frame is
        late (counted in ``late_samples``): it goes with the next frame."""
        if stamp_ns <= self.last_released_ns:
            self.late_samples += 1
            self.late_by_kind[kind] = self.late_by_kind.get(kind, 0) + 1
        heapq.heappush(self._samples, (stamp_ns, _RANK[kind], next(self._order), kind, value))
        if kind == "v":
            self.newest_velocity_ns = max(self.newest_velocity_ns, stamp_ns)
        if len(self._samples) > self.max_samples:
            heapq.heappop(self._samples)
            self.dropped_samples += 1

    def add_frame(self, stamp_ns: int, message: Any, arrival_s: float) -> None:
        """A Bearings frame stamped stamp_ns (the image's stamp), arrived at arrival_s."""
        heapq.heappush(self._frames, _Frame(stamp_ns, next(self._order), arrival_s, message))

    @property
    def pending_frames(self) -> int:
        return len(self._frames)

    def next_deadline(self) -> float | None:
        """When the oldest waiting frame times out (local seconds), or None with no frame."""
        return self._frames[0].arrival_s + self.max_wait_s if self._frames else None

    def release(self, now_s: float) -> list[Release]:
        """Every frame that can go now, oldest stamp first, each with its samples."""
        out = []
        while self._frames:
            frame = self._frames[0]
            complete = self.newest_velocity_ns > frame.stamp_ns
            timed_out = now_s >= frame.arrival_s + self.max_wait_s
            if not (complete or timed_out):
                break
            heapq.heappop(self._frames)
            if frame.stamp_ns <= self.last_released_ns:
                self.skipped += 1
                continue
            self.last_released_ns = frame.stamp_ns
            samples = []
            while self._samples and self._samples[0][0] <= frame.stamp_ns:
                stamp, _, _, kind, value = heapq.heappop(self._samples)
                samples.append((stamp, kind, value))
            if timed_out and not complete:
                self.timed_out += 1
            out.append(Release(frame.stamp_ns, frame.message, samples,
                               timed_out and not complete))
        return out
