"""Putting the estimator's inputs back in stamp order, whatever order they arrive in.

Velocity samples, GPS fixes, velocity commands and Bearings frames come on four keys, and
nothing orders one key against another on arrival: under load (a replay at 4x, a busy machine) a
frame can overtake the velocity samples stamped before it. Alg. 1 must see, before the frame
stamped T, every velocity and GPS sample stamped at or before T (the velocity averaged per image
is the one measured up to that image) and every command stamped before T (the navigation filter
integrates the commanded velocity), as the lockstep runtime and the offline replay feed it: a
command stamped T goes after the frame T, as the lockstep tick runs the control task last.

`InputBuffer` keeps them until a frame can be released: once a velocity sample stamped after
T has arrived (the telemetry is published in stamp order on one key, so every sample up to T is
in, and the GPS fix of T, published in the same tick, too) and a command stamped at or after T
(the master publishes in stamp order; live, the image reaches the estimator after the vision's
delay, by when these have long arrived) unless the commands trail the telemetry by more than
``max_wait_s`` (none yet, a master that stopped, a delayed link: they are then not waited for
but fed as they come, which is when the vehicle flies them); or ``max_wait_s`` after the frame
arrived (a telemetry stream that stopped must not stall the estimator; such frames are counted
in ``timed_out``). Frames are released in stamp order, samples too (velocity, GPS, then command
at equal stamps); a frame stamped at or before an already released frame is skipped
(``skipped``). No I/O, no locking: the service holds its lock.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Most samples kept waiting for a frame (a stalled camera): the oldest go first.
MAX_SAMPLES = 20000
#: Samples with equal stamps are fed velocity first, then GPS, then the frame, then the command
#: (the lockstep tick's order, and the offline replay's).
_RANK = {"v": 0, "gps": 1, "cmd": 3}
_FRAME_RANK = 2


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
    samples: list[tuple[int, str, np.ndarray]]   # (stamp_ns, "v", "gps" or "cmd", value)
    timed_out: bool


class InputBuffer:
    """Samples and frames in, frames with their samples out, in stamp order (see module doc)."""

    def __init__(self, max_wait_s: float = 0.05, max_samples: int = MAX_SAMPLES) -> None:
        if not max_wait_s >= 0:
            raise ValueError("max_wait_s must be >= 0")
        self.max_wait_s = float(max_wait_s)
        self.max_samples = int(max_samples)
        self.newest_velocity_ns = -1
        self.newest_command_ns = -1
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
        """A velocity ("v"), GPS ("gps") or command ("cmd") sample. One that should have gone
        with an already released frame is late (counted in ``late_samples``): it goes with the
        next frame."""
        if (stamp_ns, _RANK[kind]) < (self.last_released_ns, _FRAME_RANK):
            self.late_samples += 1
            self.late_by_kind[kind] = self.late_by_kind.get(kind, 0) + 1
        heapq.heappush(self._samples, (stamp_ns, _RANK[kind], next(self._order), kind, value))
        if kind == "v":
            self.newest_velocity_ns = max(self.newest_velocity_ns, stamp_ns)
        elif kind == "cmd":
            self.newest_command_ns = max(self.newest_command_ns, stamp_ns)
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
            commands_in = (self.newest_command_ns < 0
                           or self.newest_command_ns >= frame.stamp_ns
                           or self.newest_velocity_ns - self.newest_command_ns
                           > self.max_wait_s * 1e9)
            complete = self.newest_velocity_ns > frame.stamp_ns and commands_in
            timed_out = now_s >= frame.arrival_s + self.max_wait_s
            if not (complete or timed_out):
                break
            heapq.heappop(self._frames)
            if frame.stamp_ns <= self.last_released_ns:
                self.skipped += 1
                continue
            self.last_released_ns = frame.stamp_ns
            samples = []
            while self._samples and self._samples[0][:2] < (frame.stamp_ns, _FRAME_RANK):
                stamp, _, _, kind, value = heapq.heappop(self._samples)
                samples.append((stamp, kind, value))
            if timed_out and not complete:
                self.timed_out += 1
            out.append(Release(frame.stamp_ns, frame.message, samples,
                               timed_out and not complete))
        return out
