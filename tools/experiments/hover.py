"""Hover: does the inverse depth hold while the camera is at rest?

A UAV of (8) hovers at 32 m for 20 s (command zero) with the paper's sensors (Sec. VI): 1 kHz
velocity with N_v = 0.5 I3, 10 Hz GPS with N_GPS = 7.5 I3, 30 Hz bearings. Two features are in
view: one converged (relative chi error drawn from N(0, 0.67 %), so below 2 %, with the matching
variance) and one unconverged (chi 50 % too large, with the map's initial variance). At rest the
bearings carry no information on chi, so neither estimate should move; what each condition does
is measured:
- `navigation`: the EKF predicts with the navigation filter's velocity (the default);
- `measured`: the EKF predicts with the averaged velocity samples (the paper's set-up).
The two conditions see the same measurements (paired seeds).

summary.json: per condition `converged_abs_err_pct_p95` (the converged feature's |error| at the
end), `unconverged_drift_pct_median` (the signed change of the unconverged feature's relative
error over the run, in percentage points), and `converged_nees_mean` with its 95 % band (the
converged feature's chi NEES at the end, mean over seeds). The top-level keys are navigation's.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import chi2

from activeteleop.services.estimator.feature_map import initial_inverse_depth
from activeteleop.services.estimator.navigation import NavigationConfig
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
from activeteleop.services.runtime.session import Rates
from activeteleop.services.uav_sim import camera as cam
from activeteleop.services.uav_sim.kinematics import UAV, UAVConfig
from activeteleop.tools.experiments.output import (
    Progress,
    plot_median_band,
    run_seeds,
    save_figure,
)

CONDITIONS = ("navigation", "measured")
DURATION_S = 20.0
#: The converged feature's relative chi error is N(0, CONVERGED_STD) redrawn until below 2 %.
CONVERGED_STD = 0.02 / 3.0
CONVERGED_BOUND = 0.02
UNCONVERGED_OFFSET = 0.5


def features(rng: np.random.Generator) -> np.ndarray:
    """Two points in view of the camera at (0, 0, 32): within 8 m east, 6 m north of the nadir,
    heights uniform in [0, 15.5] m."""
    return np.column_stack([rng.uniform(-8.0, 8.0, 2), rng.uniform(-6.0, 6.0, 2),
                            rng.uniform(0.0, 15.5, 2)])


def initial_errors(rng: np.random.Generator) -> np.ndarray:
    """Relative chi errors at the start: converged (|e| < 2 %), unconverged (+50 %)."""
    while True:
        e = rng.normal(0.0, CONVERGED_STD)
        if abs(e) < CONVERGED_BOUND:
            return np.array([e, UNCONVERGED_OFFSET])


def _start(node: EstimatorNode, ids: np.ndarray, bearings: np.ndarray, chi_true: np.ndarray,
           errors: np.ndarray) -> None:
    """The first image (at t = 0), then each feature's chi set to its drawn error with the
    variance that goes with it (the converged one's spread, the map's initial variance for the
    other)."""
    node.on_frame(0.0, ids, bearings)
    fmap = node.map
    rows = fmap.rows(np.arange(2))
    _, prior_std = initial_inverse_depth(fmap.config, bearings)
    stds = np.array([CONVERGED_STD * chi_true[0], prior_std[1]])
    for row, chi, e, std in zip(rows, chi_true, errors, stds, strict=True):
        fmap.x[row, 3] = chi * (1.0 + e)
        fmap.P[row, 3, :] = fmap.P[row, :, 3] = 0.0
        fmap.P[row, 3, 3] = std**2


def run_condition(seed: int, condition: str, duration_s: float, on_progress=None,
                  navigation: NavigationConfig | None = None,
                  uav_config: UAVConfig | None = None) -> dict[str, np.ndarray]:
    """One hovering run; the measurements depend on the seed only. `navigation` replaces the
    navigation filter's defaults and `uav_config` the UAV's (a tracking error: the sensitivity
    table of docs/models.md). Each tick runs the sensors at t, then the command and the UAV's
    step, as the lockstep session does."""
    rng = np.random.default_rng([11, seed])
    sensor_rng, camera_rng = rng.spawn(2)
    world = features(rng)
    errors = initial_errors(rng)
    rates = Rates()
    uav = UAV(UAVConfig() if uav_config is None else uav_config, sensor_rng)
    camera = cam.CameraConfig(always_in_view=True)
    config = EstimatorConfig(velocity_input=condition)
    if navigation is not None:
        config = replace(config, navigation=navigation)
    node = EstimatorNode(config)
    rows = None
    n_ticks = round(duration_s * rates.velocity_hz)
    gps_every = round(rates.velocity_hz / rates.gps_hz)
    frame_every = round(rates.velocity_hz / rates.camera_hz)
    dt = 1.0 / rates.velocity_hz
    t_frames, err, nees = [], [], []
    for k in range(n_ticks + 1):
        t = k * dt
        node.on_velocity(t, uav.measure_velocity())
        if k % gps_every == 0:
            node.on_gps(t, uav.measure_gps())
        if k % frame_every == 0:
            ids, bearings = cam.observe(camera, uav.position, world, camera_rng)
            chi_true = cam.true_inverse_depth(uav.position, world)
            if rows is None:
                _start(node, ids, bearings, chi_true, errors)
                rows = node.map.rows(np.arange(2))
            else:
                node.on_frame(t, ids, bearings)
            chi_hat = node.map.x[rows, 3]
            t_frames.append(t)
            err.append((chi_hat - chi_true) / chi_true)
            nees.append((chi_hat[0] - chi_true[0]) ** 2 / node.map.P[rows[0], 3, 3])
            if on_progress is not None and len(t_frames) % 30 == 0:
                on_progress(k / n_ticks)
        uav.command(np.zeros(2), t)
        node.on_command(t, uav.setpoint)
        uav.step(t, dt)
    e = np.array(err)
    return {"t": np.array(t_frames), "converged_err_pct": 100.0 * e[:, 0],
            "unconverged_err_pct": 100.0 * e[:, 1], "converged_nees": np.array(nees)}


def run_seed(seed: int, duration_s: float, progress: Progress) -> dict[str, np.ndarray]:
    columns: dict[str, np.ndarray] = {}
    for condition in CONDITIONS:
        with progress.run() as on_progress:
            cols = run_condition(seed, condition, duration_s, on_progress)
        columns["t"] = cols.pop("t")
        columns.update({f"{name}_{condition}": value for name, value in cols.items()})
    return columns


def nees_band(m: int) -> list[float]:
    """Two-sided 95 % band of the mean of m chi^2(1) values."""
    return [float(v) for v in chi2.ppf([0.025, 0.975], m) / m]


def summarise(per_seed: list[dict[str, np.ndarray]], duration_s: float) -> dict:
    summary: dict = {"seeds": len(per_seed), "duration_s": duration_s,
                     "converged_nees_band95": nees_band(len(per_seed))}
    for c in CONDITIONS:
        final = np.array([cols[f"converged_err_pct_{c}"][-1] for cols in per_seed])
        drift = np.array([cols[f"unconverged_err_pct_{c}"][-1]
                          - cols[f"unconverged_err_pct_{c}"][0] for cols in per_seed])
        nees = np.array([cols[f"converged_nees_{c}"][-1] for cols in per_seed])
        summary[c] = {
            "converged_abs_err_pct_p95": float(np.percentile(np.abs(final), 95)),
            "unconverged_drift_pct_median": float(np.median(drift)),
            "unconverged_drift_pct_iqr": [float(v) for v in np.percentile(drift, [25, 75])],
            "converged_nees_mean": float(nees.mean()),
        }
    for key in ("converged_abs_err_pct_p95", "unconverged_drift_pct_median",
                "converged_nees_mean"):
        summary[key] = summary["navigation"][key]
    return summary


def plot(per_seed: list[dict[str, np.ndarray]], out: Path) -> None:
    t = per_seed[0]["t"]
    styles = {"navigation": ("tab:blue", "navigation filter"),
              "measured": ("tab:red", "measured velocity (paper)")}
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    for ax, feature, title in zip(axes, ("converged", "unconverged"),
                                  ("converged feature", "unconverged feature (+50 %)"),
                                  strict=True):
        for c, (color, label) in styles.items():
            runs = np.array([cols[f"{feature}_err_pct_{c}"] for cols in per_seed])
            plot_median_band(ax, t, runs, color, label)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("(chi_hat - chi) / chi [%]")
        ax.set_title(title)
    axes[0].legend()
    fig.suptitle(f"Hover: camera at rest, {len(per_seed)} seeds (IQR shaded)")
    save_figure(fig, out / "hover_chi_error.png")


def run(seeds: int, out: Path, progress: bool = True, duration_s: float = DURATION_S) -> dict:
    def finish(per_seed: list[dict[str, np.ndarray]]) -> dict:
        plot(per_seed, out)
        return summarise(per_seed, duration_s)

    return run_seeds(
        "hover", seeds, len(CONDITIONS), out, progress,
        run_seed=lambda seed, bar: run_seed(seed, duration_s, bar),
        finish=finish,
    )

