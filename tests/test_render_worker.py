"""The simulator's camera thread (services/uav_sim/render_worker.py): frames off the loop, the
newest pose wins, a failed frame does not stop it."""

from __future__ import annotations

import threading
import time

import numpy as np

from activeteleop.services.uav_sim.render_worker import RenderWorker


def test_requests_never_block_and_the_newest_pose_replaces_a_waiting_one():
    gate = threading.Event()
    published: list[tuple[float, int]] = []

    def render(position):
        gate.wait(5.0)
        return np.full((2, 2, 3), position[0])

    worker = RenderWorker(render, lambda px, stamp: published.append((px[0, 0, 0], stamp)))
    worker.start()
    t0 = time.perf_counter()
    worker.request(np.array([1.0, 0.0, 32.0]), 100)     # taken by the thread, rendering
    time.sleep(0.1)
    worker.request(np.array([2.0, 0.0, 32.0]), 200)     # waits
    worker.request(np.array([3.0, 0.0, 32.0]), 300)     # replaces it
    assert time.perf_counter() - t0 < 0.5                # the loop was never held
    gate.set()
    worker.close()
    assert published == [(1.0, 100), (3.0, 300)]
    assert (worker.rendered, worker.replaced) == (2, 1)


def test_a_failed_render_is_counted_and_the_next_frame_still_comes():
    published = []

    def render(position):
        if position[0] < 0:
            raise RuntimeError("no scene")
        return np.zeros((1, 1, 3))

    worker = RenderWorker(render, lambda px, stamp: published.append(stamp)).start()
    worker.request(np.array([-1.0, 0.0, 0.0]), 1)
    time.sleep(0.2)
    worker.request(np.array([1.0, 0.0, 0.0]), 2)
    worker.close()
    assert published == [2] and worker.failed == 1
