"""Benchmark of the vision front end on rendered frames, and of the renderer itself.

Scene: the 225-feature exploration (jittered 15 x 15 grid, 10 m spacing, heights in
[0, 15.5] m) as ArUco-marked pillars (`uav_sim.render`), seen from 32 m by the downward camera
with a 90 degree HFOV from FRAMES positions spread over the grid.

- Vision: `MarkerDetector.detect` (RGB -> grey, ArUco detection, undistortion, diagonal
  centres, bearings) on the RGB frames of the stack's renderer (the ray caster), which are
  rendered once and then cycled through for at least LOOP_SECONDS after a warm-up.
  fps = 1 / (median time of one frame); fps_mean is frames / total time. Timed with OpenCV's
  default thread count and with one thread (`cv2.setNumThreads(1)`). Target: 100 fps or more
  at 640 x 480.
- Render: median ms of one frame over RENDER_REPEATS frames at 320 x 240 and 640 x 480: the
  stack's ray caster (`RaycastWorld`), and pybullet's `MarkerWorld` (TinyRenderer,
  single-threaded) with the composited ground (its default) and with the ground plane as a
  pybullet body.
- Accuracy on the same frames: the largest angle between a detected bearing and
  `camera.true_bearings` of the marker centre, over the markers fully in view and unhidden,
  in units of one pixel's angle 1/f.

Figures are printed, never asserted.
"""

from __future__ import annotations

import statistics
import time

import cv2
import numpy as np

from activeteleop.protocol import paper
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig, true_bearings
from activeteleop.services.uav_sim.marker_scene import RenderedWorld, expected_detectable
from activeteleop.services.uav_sim.raycast_render import RaycastWorld
from activeteleop.services.uav_sim.render import MarkerWorld
from activeteleop.services.vision.detector import MarkerDetector
from activeteleop.tools.bench.rows import write_rows

RESOLUTIONS = ((640, 480), (320, 240))
FRAMES = 8
LOOP_SECONDS = 2.0
RENDER_REPEATS = 15
TARGET_FPS = 100.0
SEED = 0


def _positions(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    xy = rng.uniform(-50.0, 50.0, (n, 2))
    return [np.array([x, y, paper.FLIGHT_ALTITUDE_M]) for x, y in xy]


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def time_detection(detector: MarkerDetector, frames: list[np.ndarray]) -> list[float]:
    """Seconds per detect() call, cycling through the frames for at least LOOP_SECONDS."""
    for img in frames:  # warm-up
        detector.detect(img)
    times: list[float] = []
    start = time.perf_counter()
    k = 0
    while time.perf_counter() - start < LOOP_SECONDS or k < 3 * len(frames):
        img = frames[k % len(frames)]
        t0 = time.perf_counter()
        detector.detect(img, stamp_ns=k)
        times.append(time.perf_counter() - t0)
        k += 1
    return times


def time_render(w: RenderedWorld, cam: CameraConfig, positions: list[np.ndarray]) -> float:
    """Median ms of one render over RENDER_REPEATS frames (after one warm-up)."""
    w.render(positions[0], cam)
    times = []
    for i in range(RENDER_REPEATS):
        t0 = time.perf_counter()
        w.render(positions[i % len(positions)], cam)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def bearing_error_px(
    cam: CameraConfig, detector: MarkerDetector, frames: list[np.ndarray],
    positions: list[np.ndarray], features: np.ndarray,
) -> tuple[float, int, int]:
    """Max bearing error (px-angles) over unhidden in-view markers; their count; misses."""
    worst, count, missed = 0.0, 0, 0
    for img, eye in zip(frames, positions, strict=True):
        det = detector.detect(img)
        expected = expected_detectable(cam, eye, features)
        found = np.zeros(len(features), bool)
        found[det.ids] = True
        missed += int((expected & ~found).sum())
        keep = expected[det.ids]
        s = true_bearings(eye, features[det.ids[keep]])
        ang = np.arccos(np.clip((s * det.bearings[keep]).sum(axis=1), -1.0, 1.0))
        if ang.size:
            worst = max(worst, float(ang.max() * cam.focal_px))
        count += int(keep.sum())
    return worst, count, missed


def run() -> list[dict[str, float | int | str]]:
    rng = np.random.default_rng(SEED)
    features = world.jittered_grid(rng)
    positions = _positions(rng, FRAMES)
    rows: list[dict[str, float | int | str]] = []
    default_threads = cv2.getNumThreads()
    raycast = RaycastWorld(features)
    with MarkerWorld(features) as fast, MarkerWorld(features, ground_mesh=True) as slow:
        for width, height in RESOLUTIONS:
            cam = CameraConfig(width=width, height=height)
            raycast_ms = time_render(raycast, cam, positions)
            render_ms = time_render(fast, cam, positions)
            render_mesh_ms = time_render(slow, cam, positions)
            frames = [raycast.render(eye, cam) for eye in positions]
            detector = MarkerDetector.for_camera(cam)
            markers = np.mean([len(detector.detect(img)) for img in frames])
            err_px, n_checked, missed = bearing_error_px(cam, detector, frames, positions,
                                                         features)
            for threads in (default_threads, 1):
                cv2.setNumThreads(threads)
                try:
                    times = time_detection(detector, frames)
                finally:
                    cv2.setNumThreads(default_threads)
                p50 = statistics.median(times)
                rows.append({
                    "resolution": f"{width}x{height}",
                    "cv_threads": threads,
                    "frames": len(times),
                    "markers_per_frame": float(markers),
                    "fps": 1.0 / p50,
                    "fps_mean": len(times) / sum(times),
                    "detect_ms_p50": 1e3 * p50,
                    "detect_ms_p99": 1e3 * _percentile(times, 99),
                    "render_raycast_ms_p50": raycast_ms,
                    "render_ms_p50": render_ms,
                    "render_ground_mesh_ms_p50": render_mesh_ms,
                    "bearing_err_px_max": err_px,
                    "bearings_checked": n_checked,
                    "markers_missed": missed,
                })
    return rows


def format_table(rows: list[dict[str, float | int | str]]) -> str:
    head = (f"{'resolution':>10} {'threads':>7} {'markers':>7} {'fps':>7} {'fps_mean':>8} "
            f"{'det_p50_ms':>10} {'det_p99_ms':>10} {'raycast_ms':>10} {'render_ms':>9} "
            f"{'render_mesh_ms':>14} "
            f"{'err_px_max':>10} {'missed':>6}")
    lines = [head]
    for r in rows:
        lines.append(
            f"{r['resolution']:>10} {r['cv_threads']:>7d} {r['markers_per_frame']:>7.1f} "
            f"{r['fps']:>7.0f} {r['fps_mean']:>8.0f} {r['detect_ms_p50']:>10.2f} "
            f"{r['detect_ms_p99']:>10.2f} {r['render_raycast_ms_p50']:>10.2f} "
            f"{r['render_ms_p50']:>9.1f} "
            f"{r['render_ground_mesh_ms_p50']:>14.1f} {r['bearing_err_px_max']:>10.2f} "
            f"{r['markers_missed']:>6d}"
        )
    return "\n".join(lines)


def main(json_path: str | None = None) -> int:
    """Print the benchmark table (and write its rows to json_path); return the exit code."""
    rows = run()
    print(f"vision: detection + bearings on rendered frames ({FRAMES} frames of the "
          "225-feature grid from 32 m, 90 deg HFOV), per-frame medians")
    print(format_table(rows))
    print("fps = 1 / median detect time; render: the ray caster (raycast_ms, the stack's), "
          "TinyRenderer with the composited ground (render_ms) and with the ground plane as "
          "a body (render_mesh_ms); err_px_max: largest "
          "bearing error of the unhidden in-view markers, in pixel angles 1/f")
    for r in rows:
        if r["resolution"] == "640x480":
            verdict = "met" if r["fps"] >= TARGET_FPS else "NOT met"
            print(f"target >= {TARGET_FPS:.0f} fps at 640x480 with {r['cv_threads']} OpenCV "
                  f"thread(s): {r['fps']:.0f} fps, {verdict}")
    write_rows(json_path, rows)
    return 0
