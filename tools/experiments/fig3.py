"""Fig. 3: one feature always in view, the master released (F_h = 0) at a non-zero position.

The force feedback alone steers the UAV: k = +1 (toward faster convergence) against k = -1
(away from it), with the autonomous law (4) as the reference of what a fully autonomous camera
gets. Each seed draws the feature (20-40 m off the start, height in [0, 15.5] m) and the
direction in which the master is released; the three conditions share both.

The released stylus: M = 0.05 kg and D = M / RELEASED_TIME_CONSTANT_S = 0.0017 N s/m per
translation, so r_m, and with it v_s = kappa r_m, decays with M/D = 30 s, the run's length: the
UAV leaves at 0.5 m/s and is still flying 0.18 m/s at 30 s, about 9.5 m in all, as the paper's
quadrotor keeps moving while the force turns it. (The default D = 0.01 N s/m, M/D = 5 s, of a
held stylus stops it after about 2.5 m, and the rest of the run is a hover.) The force (12) is
orthogonal to v_s, so it turns the flight and never changes its speed: both signs of k fly the
same distance.

Metrics per condition: the first passage of the relative chi error under 5 %, the time after
which it stays under 5 % (`convergence_s`; the run's length if it ends above), the ISE over
0-10 s, and how many seeds converge; paired over seeds, k = +1 against k = -1: wins and the
two-sided sign test p-value of each, and the median ratio +1/-1 with its bootstrap 95 %
interval (where k = -1's values are positive).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from activeteleop.services.autopilot.node import AutopilotConfig
from activeteleop.services.estimator.node import EstimatorConfig
from activeteleop.services.master.device import DeviceParams
from activeteleop.services.master.node import MasterConfig
from activeteleop.services.operator.arm import ReleasedMaster
from activeteleop.services.runtime.session import SessionConfig, TeleopSession
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.tools.experiments import metrics
from activeteleop.tools.experiments.output import (
    Progress,
    plot_median_band,
    run_seeds,
    save_figure,
)

CONDITIONS = ("k_plus", "k_minus", "autopilot")
DURATION_S = 30.0
ISE_WINDOW_S = 10.0
#: M/D of the released stylus (s), see the module docstring.
RELEASED_TIME_CONSTANT_S = 30.0
#: The master is released 1 cm from rest: v_s(0) = kappa * 0.01 m = 0.5 m/s with kappa = 50.
RELEASE_OFFSET_M = 0.01


def released_master() -> MasterConfig:
    """The master with the released stylus's damping D = M / RELEASED_TIME_CONSTANT_S on the
    translations (the rotations keep theirs)."""
    device = DeviceParams()
    damping = device.damping.copy()
    damping[:3] = device.mass[:3] / RELEASED_TIME_CONSTANT_S
    return MasterConfig(device=replace(device, damping=damping))


def session_config(condition: str, duration_s: float) -> SessionConfig:
    base = SessionConfig(duration_s=duration_s, camera=CameraConfig(always_in_view=True),
                         master=released_master())
    if condition == "autopilot":
        return replace(base, autopilot=AutopilotConfig())
    gain = 1.0 if condition == "k_plus" else -1.0
    return replace(base, estimator=EstimatorConfig(gain=gain))


def run_seed(seed: int, duration_s: float, progress: Progress) -> dict[str, np.ndarray]:
    """Run the three conditions for one seed; returns time and relative chi error columns."""
    rng = np.random.default_rng([3, seed])
    feature = world.single_offset_feature(rng)
    angle = rng.uniform(0.0, 2.0 * np.pi)
    x_m0 = np.zeros(6)
    x_m0[:2] = RELEASE_OFFSET_M * np.array([np.cos(angle), np.sin(angle)])
    columns: dict[str, np.ndarray] = {}
    for condition in CONDITIONS:
        config = session_config(condition, duration_s)
        if condition == "autopilot":
            v0 = config.master.velocity_scale * x_m0[:2]
            config = replace(config, autopilot_initial_velocity=(float(v0[0]), float(v0[1])))
        with progress.run() as on_progress:
            record = TeleopSession(config, feature, ReleasedMaster(), seed, x_m0).run(on_progress)
        a = record.arrays()
        columns["t"] = a["t"]
        columns[f"chi_error_{condition}"] = metrics.relative_chi_error(
            a["chi_hat"][:, 0], a["chi_true"][:, 0]
        )
        columns[f"force_{condition}"] = np.linalg.norm(a["f_a"], axis=1)
        columns[f"x_{condition}"] = a["uav_xy"][:, 0]
        columns[f"y_{condition}"] = a["uav_xy"][:, 1]
    for axis, value in zip("xyz", feature[0], strict=True):
        columns[f"feature_{axis}"] = np.full(columns["t"].shape, value)
    return columns


def summarise(per_seed: list[dict[str, np.ndarray]], duration_s: float) -> dict:
    summary: dict = {"seeds": len(per_seed), "threshold": 0.05, "duration_s": duration_s,
                     "ise_window_s": ISE_WINDOW_S,
                     "released_time_constant_s": RELEASED_TIME_CONSTANT_S}
    per_metric: dict[str, dict[str, list[float]]] = {
        m: {c: [] for c in CONDITIONS} for m in ("convergence_s", "first_passage_s", "ise")}
    for cols in per_seed:
        t = cols["t"]
        for c in CONDITIONS:
            e = cols[f"chi_error_{c}"]
            per_metric["convergence_s"][c].append(metrics.convergence_time(t, e, duration_s))
            per_metric["first_passage_s"][c].append(
                metrics.first_passage_time(t, e, duration_s))
            per_metric["ise"][c].append(metrics.integral(t, e**2, until=ISE_WINDOW_S))
    for c in CONDITIONS:
        conv = per_metric["convergence_s"][c]
        summary[c] = {
            "median_convergence_s": float(np.median(conv)),
            "median_first_passage_s": float(np.median(per_metric["first_passage_s"][c])),
            "median_ise": float(np.median(per_metric["ise"][c])),
            "converged": int(sum(v < duration_s for v in conv)),
            **{name: values[c] for name, values in per_metric.items()},
        }
    summary["paired"] = {}
    rng = np.random.default_rng(2017)
    for name, values in per_metric.items():
        plus, minus = np.array(values["k_plus"]), np.array(values["k_minus"])
        paired = {"wins": int(np.sum(plus < minus)), "losses": int(np.sum(plus > minus)),
                  "sign_test_p": metrics.sign_test_p(plus, minus)}
        if np.all(minus > 0):
            paired["median_ratio"] = float(np.median(plus / minus))
            paired["ratio_ci95"] = metrics.bootstrap_median_ratio_ci(plus, minus, rng)
        summary["paired"][name] = paired
    summary["wins"] = summary["paired"]["convergence_s"]["wins"]
    return summary


def plot(per_seed: list[dict[str, np.ndarray]], out: Path) -> None:
    styles = {"k_plus": ("tab:blue", "k = +1"), "k_minus": ("tab:red", "k = -1"),
              "autopilot": ("tab:gray", "autopilot (4)")}
    fig, ax = plt.subplots(figsize=(7, 4))
    for c, (color, label) in styles.items():
        errs = np.array([cols[f"chi_error_{c}"] for cols in per_seed])
        plot_median_band(ax, per_seed[0]["t"], errs, color, label)
    ax.axhline(0.05, color="k", lw=0.8, ls="--", label="5%")
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|chi_hat - chi| / chi")
    ax.set_title(f"Fig. 3: chi error, released master, {len(per_seed)} seeds (IQR shaded)")
    ax.legend()
    save_figure(fig, out / "fig3_chi_error.png")

    fig, ax = plt.subplots(figsize=(5, 5))
    cols = per_seed[0]
    for c, (color, label) in styles.items():
        ax.plot(cols[f"x_{c}"], cols[f"y_{c}"], color=color, label=label)
    ax.plot(cols["feature_x"][0], cols["feature_y"][0], "k*", ms=12,
            label=f"feature (height {cols['feature_z'][0]:.1f} m)")
    ax.plot(0.0, 0.0, "ko", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title("UAV paths from the origin, seed 0")
    ax.legend()
    save_figure(fig, out / "fig3_paths_seed0.png")


def run(seeds: int, out: Path, progress: bool = True, duration_s: float = DURATION_S) -> dict:
    def finish(per_seed: list[dict[str, np.ndarray]]) -> dict:
        plot(per_seed, out)
        return summarise(per_seed, duration_s)

    return run_seeds(
        "fig3", seeds, len(CONDITIONS), out, progress,
        run_seed=lambda seed, bar: run_seed(seed, duration_s, bar),
        finish=finish,
    )
