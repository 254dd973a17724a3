"""The simulator's camera off its 200 Hz loop: a thread that renders the newest requested pose.

At each camera deadline the loop asks for a frame (`request`: the UAV's position at that tick
and the tick's stamp, the frame's exposure time) and goes on with its next tick; the worker
renders the pose and hands the pixels and the stamp to `publish` (the image message, its
encoding and the put). A renderer keeps the interpreter lock for much of a frame (pybullet
for all of it), so a tick that falls in a render may still wait for it; with the ray caster's
1.4 ms frames (320 x 240) no tick is late (docs/benchmarks.md). A request
made while a frame is still rendering replaces the one still waiting, if any (the newest pose
wins; counted in `replaced`): frames never queue up behind a slow renderer, and an image is
never older than one render. With a `priority`, the thread runs in SCHED_FIFO at it
(runtime/realtime.py's SIM_RENDER; logged where refused).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import numpy as np

from activeteleop.services.runtime.realtime import realtime_thread

_log = logging.getLogger(__name__)


class RenderWorker:
    """Renders requested poses on its own thread (see the module doc)."""

    def __init__(self, render: Callable[[np.ndarray], np.ndarray],
                 publish: Callable[[np.ndarray, int], None], priority: int = 0) -> None:
        self._render, self._publish = render, publish
        self._priority = priority
        self._cond = threading.Condition()
        self._waiting: tuple[np.ndarray, int] | None = None
        self._closed = False
        self.rendered = 0
        self.replaced = 0
        self.failed = 0
        self._thread = threading.Thread(target=self._run, name="render", daemon=True)

    def start(self) -> RenderWorker:
        self._thread.start()
        return self

    def request(self, position: np.ndarray, stamp_ns: int) -> None:
        """Render this pose next (never blocks)."""
        with self._cond:
            if self._waiting is not None:
                self.replaced += 1
            self._waiting = (np.array(position, dtype=float), int(stamp_ns))
            self._cond.notify()

    def _run(self) -> None:
        if self._priority:
            refused = realtime_thread(self._priority)
            _log.info("render thread: %s", refused or f"SCHED_FIFO priority {self._priority}")
        while True:
            with self._cond:
                while self._waiting is None and not self._closed:
                    self._cond.wait()
                if self._waiting is None:
                    return
                position, stamp = self._waiting
                self._waiting = None
            try:
                self._publish(self._render(position), stamp)
                self.rendered += 1
            except Exception:  # one bad frame must not stop the camera
                self.failed += 1
                _log.exception("rendering the frame stamped %d failed", stamp)

    def close(self, timeout_s: float = 5.0) -> None:
        """Render what is waiting, then stop the thread."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
