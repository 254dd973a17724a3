"""Benchmark of one estimator step: the batched EKF against filterpy's EKF in a Python loop.

One step is `ekf.predict` then `ekf.update` of all N features (paper (1)-(2), Sec. II). The
reference is filterpy 2.0.0's `ExtendedKalmanFilter`, one filter object per feature, stepped in
a Python loop with the same model: `predict_x` uses `dynamics.transition`, F and Q come from
`dynamics.state_jacobian` and `ekf.process_cov` of that feature, and the update gets z as a
(3, 1) column with H = [I3 0], h(x) = s and R = bearing_std^2 I3.

filterpy is slow, so it is timed on at most `FILTERPY_FEATURES` features and scaled linearly to
N (its cost is a per-feature loop, so this is exact up to cache effects).

The measurement is on one core: the process is pinned to one CPU (Linux `sched_setaffinity`)
and, when threadpoolctl is installed, BLAS is limited to one thread. Times are medians over
repeats of per-step means, after a warm-up; they are printed, never asserted. A second table
times one 1 kHz input of the estimator node (a command and a velocity sample) with each
velocity input: the navigation filter's cost per sample.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from activeteleop.services.estimator import dynamics, ekf
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
from activeteleop.tools.bench.rows import write_rows

DEFAULT_SIZES = (25, 225, 2000, 10_000)
FILTERPY_FEATURES = 225
DT = 1.0 / 33.0
BEARING_STD = 3e-3
SPEED = 2.0  # m/s
SAMPLE_SECONDS = 0.05  # each timing sample runs the step for at least this long
REPEATS = 11  # samples per measurement; the median is reported
TARGET_RATIO_N = 225
TARGET_RATIO = 50.0
TARGET_MS_N = 10_000
TARGET_MS = 5.0


@dataclass(frozen=True)
class Scenario:
    """Inputs of one estimator step for n features seen by a downward camera."""

    x: np.ndarray  # (n, 4) prior states
    P: np.ndarray  # (n, 4, 4) prior covariances
    z: np.ndarray  # (n, 3) measured unit bearings after the step
    v: np.ndarray  # (3,) camera linear velocity (camera frame)
    omega: np.ndarray  # (3,) camera angular velocity
    dt: float
    noise: ekf.EKFNoise


def make_scenario(n: int, seed: int = 0) -> Scenario:
    """Points 15-35 m in front of (below) a downward camera moving at about 2 m/s.

    The optical axis is +z, pointing down; points lie within a +-35 deg cone. The filter state
    starts from a noisy bearing and a wrong inverse depth (1/25 m) and is run for a few steps so
    that the covariances carry the bearing/depth correlations of a running filter.
    """
    rng = np.random.default_rng(seed)
    depth = rng.uniform(15.0, 35.0, n)
    lateral = np.tan(np.deg2rad(35.0)) * depth[:, None] * rng.uniform(-1.0, 1.0, (n, 2))
    points = np.column_stack([lateral, depth])
    direction = rng.normal(size=3)
    v = SPEED * direction / np.linalg.norm(direction)
    omega = np.zeros(3)
    noise = ekf.EKFNoise(
        velocity_cov=0.5 / 33.0 * np.eye(3), rate_cov=np.zeros((3, 3)), bearing_std=BEARING_STD
    )

    def measure(p: np.ndarray) -> np.ndarray:
        s = p / np.linalg.norm(p, axis=1, keepdims=True)
        s = s + BEARING_STD * rng.normal(size=s.shape)
        return s / np.linalg.norm(s, axis=1, keepdims=True)

    x, P = ekf.initial_state(measure(points), np.full(n, 1.0 / 25.0), BEARING_STD, np.full(n, 0.02))
    for _ in range(5):
        points = points - v * DT  # static points seen from a camera of constant orientation
        x, P = ekf.predict(x, P, v, omega, DT, noise)
        x, P = ekf.update(x, P, measure(points), noise)
    points = points - v * DT
    return Scenario(x=x, P=P, z=measure(points), v=v, omega=omega, dt=DT, noise=noise)


def batched_step(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """One estimator step of all features: ekf.predict then ekf.update."""
    x, P = ekf.predict(sc.x, sc.P, sc.v, sc.omega, sc.dt, sc.noise)
    return ekf.update(x, P, sc.z, sc.noise)


def _make_filterpy_class() -> type:
    from filterpy.kalman import ExtendedKalmanFilter

    class FeatureEKF(ExtendedKalmanFilter):
        """filterpy EKF of one feature whose prediction is the Euler step of (1)-(2)."""

        def __init__(self, v: np.ndarray, omega: np.ndarray, dt: float) -> None:
            super().__init__(dim_x=dynamics.STATE_DIM, dim_z=dynamics.MEAS_DIM)
            self.v, self.omega, self.dt = v, omega, dt

        def predict_x(self, u: object = 0) -> None:
            x = dynamics.transition(self.x.T, self.v, self.omega, self.dt)
            self.x = ekf.normalise_bearings(x).T

    return FeatureEKF


_H = dynamics.measurement_jacobian()


def _hjacobian(x: np.ndarray) -> np.ndarray:
    return _H


def _hx(x: np.ndarray) -> np.ndarray:
    return x[:3]


class FilterpyLoop:
    """One filterpy EKF per feature of the first k features of a scenario, stepped in a loop."""

    def __init__(self, sc: Scenario, k: int) -> None:
        cls = _make_filterpy_class()
        self.sc, self.k = sc, k
        self.filters = [cls(sc.v, sc.omega, sc.dt) for _ in range(k)]
        self.R = sc.noise.measurement_cov()
        self.reset()

    def reset(self) -> None:
        """Put every filter back at the scenario's prior (x, P)."""
        for i, f in enumerate(self.filters):
            f.x = self.sc.x[i].reshape(-1, 1).copy()
            f.P = self.sc.P[i].copy()

    def step(self) -> None:
        sc = self.sc
        for i, f in enumerate(self.filters):
            xi = f.x.T
            f.F = dynamics.state_jacobian(xi, sc.v, sc.omega, sc.dt)[0]
            f.Q = ekf.process_cov(xi, sc.noise, sc.dt)[0]
            f.predict()
            f.update(sc.z[i].reshape(3, 1), _hjacobian, _hx, R=self.R)
            f.x = ekf.normalise_bearings(f.x.T).T

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        x = np.stack([f.x[:, 0] for f in self.filters])
        P = np.stack([f.P for f in self.filters])
        return x, P


def median_ms(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    """Median over `repeats` samples of the mean time of one call of fn, in ms (after warm-up)."""
    fn()  # warm-up
    start = time.perf_counter()
    fn()
    once = time.perf_counter() - start
    number = max(1, int(SAMPLE_SECONDS / max(once, 1e-9)))
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - start) / number)
    return 1e3 * statistics.median(samples)


@contextmanager
def one_core() -> Iterator[list[str]]:
    """Run the body on one CPU with BLAS limited to one thread where possible; yield notes."""
    notes: list[str] = []
    saved_affinity = None
    if hasattr(os, "sched_setaffinity"):
        saved_affinity = os.sched_getaffinity(0)
        cpu = min(saved_affinity)
        os.sched_setaffinity(0, {cpu})
        notes.append(f"process pinned to CPU {cpu}")
    else:
        notes.append("cannot pin the process to one CPU on this platform")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        threadpool_limits = None
        notes.append("threadpoolctl not installed: BLAS thread count not limited")
    try:
        if threadpool_limits is None:
            yield notes
        else:
            with threadpool_limits(limits=1):
                notes.append("BLAS limited to 1 thread (threadpoolctl)")
                yield notes
    finally:
        if saved_affinity is not None:
            os.sched_setaffinity(0, saved_affinity)


def run(sizes: list[int]) -> tuple[list[dict[str, float]], list[float]]:
    """Time both implementations at every size; return the rows and the max |difference|."""
    rows: list[dict[str, float]] = []
    diffs: list[float] = []
    for n in sizes:
        sc = make_scenario(n)
        batched_ms = median_ms(lambda sc=sc: batched_step(sc))

        k = min(n, FILTERPY_FEATURES)
        loop = FilterpyLoop(sc, k)
        loop.step()
        x_ref, P_ref = loop.result()
        x_b, P_b = batched_step(sc)
        diffs.append(float(max(np.abs(x_b[:k] - x_ref).max(), np.abs(P_b[:k] - P_ref).max())))
        loop.reset()
        filterpy_ms = median_ms(loop.step, repeats=5) * n / k
        rows.append(
            {"n": n, "batched_ms": batched_ms, "filterpy_ms": filterpy_ms,
             "ratio": filterpy_ms / batched_ms}
        )
    return rows, diffs


def velocity_sample_us(velocity_input: str, samples: int = 2000) -> float:
    """Median cost (microseconds) of one 1 kHz input of the estimator node, a command and a
    velocity sample (on_command + on_velocity), with the given velocity input."""
    node = EstimatorNode(EstimatorConfig(velocity_input=velocity_input))
    rng = np.random.default_rng(0)
    v = np.array([1.0, 0.5, 0.0]) + rng.normal(0.0, 0.7, (samples, 3))
    command = np.array([1.0, 0.5])
    clock = iter(range(10**9))

    def feed() -> None:
        for k in range(samples):
            t = next(clock) * 1e-3
            node.on_command(t, command)
            node.on_velocity(t, v[k])

    return 1e3 * median_ms(feed, repeats=5) / samples


def format_table(rows: list[dict[str, float]]) -> str:
    lines = [f"{'n':>7} {'batched_ms':>11} {'filterpy_ms':>12} {'ratio':>8}"]
    for r in rows:
        lines.append(
            f"{r['n']:>7d} {r['batched_ms']:>11.3f} {r['filterpy_ms']:>12.2f} {r['ratio']:>8.1f}"
        )
    return "\n".join(lines)


def _targets(rows: list[dict[str, float]]) -> list[str]:
    by_n = {r["n"]: r for r in rows}
    out = []
    if TARGET_RATIO_N in by_n:
        ratio = by_n[TARGET_RATIO_N]["ratio"]
        verdict = "met" if ratio >= TARGET_RATIO else "NOT met"
        out.append(f"target >= {TARGET_RATIO:.0f}x at N={TARGET_RATIO_N}: {ratio:.1f}x, {verdict}")
    if TARGET_MS_N in by_n:
        ms = by_n[TARGET_MS_N]["batched_ms"]
        verdict = "met" if ms < TARGET_MS else "NOT met"
        out.append(f"target < {TARGET_MS:.0f} ms at N={TARGET_MS_N}: {ms:.2f} ms, {verdict}")
    return out


def main(json_path: str | None = None, sizes: list[int] | None = None) -> int:
    """Print the benchmark table (and write its rows to json_path); return the exit code."""
    sizes = list(DEFAULT_SIZES) if sizes is None else sizes
    if not sizes or any(n < 1 for n in sizes):
        print("sizes must be positive feature counts")
        return 2
    with one_core() as notes:
        rows, diffs = run(sizes)
        sample_rows = [{"velocity_input": mode, "us_per_sample": velocity_sample_us(mode)}
                       for mode in ("measured", "navigation")]
    print("one estimator step (ekf.predict + ekf.update of all N features), median ms")
    print(format_table(rows))
    print(f"filterpy_ms: filterpy timed on K = min(N, {FILTERPY_FEATURES}) features, "
          "scaled linearly to N (x N/K)")
    print(f"max |batched - filterpy| over the timed features: {max(diffs):.2e}")
    print("; ".join(notes))
    for line in _targets(rows):
        print(line)
    print("one 1 kHz input of the node (on_command + on_velocity), median us:")
    for r in sample_rows:
        print(f"  velocity_input {r['velocity_input']:>10}: {r['us_per_sample']:6.1f} us "
              f"({r['us_per_sample'] / 10:.1f} % of a core at 1 kHz)")
    write_rows(json_path, rows + sample_rows)
    return 0
