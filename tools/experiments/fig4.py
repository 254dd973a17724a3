"""Fig. 4 and 5: 25 features always in view, the simulated operator exploring, with the force
feedback on against off.

Per seed the features and the operator's intended path (a smooth wander from hover,
`WanderIntention`) are drawn once and shared by both conditions; only the force differs. The
features lie in a 20 m square whose centre is 25 m from the start in a random direction (a
cluster of interest beside the UAV, heights in [0, 15.5] m), and are all in view (the paper's
assumption). The operator holds the stylus with the compliant arm of `ArmParams`.

Besides the integral of chi_tot (`wins`: seeds where feedback lowers it), the summary has the
mean direction quality of the flight (metrics.direction_quality, (3) per unit speed) and
`direction_wins`, the seeds where the feedback raised it: what the force, orthogonal to v_s,
acts on directly.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from activeteleop.services.operator.arm import ArmParams, HumanArm, WanderIntention
from activeteleop.services.runtime.session import SessionConfig, TeleopSession
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.tools.experiments import metrics
from activeteleop.tools.experiments.output import (
    Progress,
    plot_median_band,
    run_seeds,
    save_figure,
    write_csv,
)

CONDITIONS = ("feedback_on", "feedback_off")
DURATION_S = 30.0
N_FEATURES = 25
CLUSTER_OFFSET_M = 25.0
CLUSTER_HALF_WIDTH_M = 10.0


def run_seed(
    seed: int, duration_s: float, progress: Progress, arm: ArmParams
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng([4, seed])
    angle = rng.uniform(0.0, 2.0 * np.pi)
    centre = (CLUSTER_OFFSET_M * np.cos(angle), CLUSTER_OFFSET_M * np.sin(angle))
    features = world.feature_cluster(rng, N_FEATURES, CLUSTER_HALF_WIDTH_M, centre)
    intention_seed = int(rng.integers(2**31))
    base = SessionConfig(duration_s=duration_s, camera=CameraConfig(always_in_view=True))
    columns: dict[str, np.ndarray] = {}
    for condition in CONDITIONS:
        config = replace(base, feedback=condition == "feedback_on")
        intention = WanderIntention(np.random.default_rng(intention_seed))
        operator = HumanArm(arm, intention, config.master.velocity_scale)
        with progress.run() as on_progress:
            record = TeleopSession(config, features, operator, seed).run(on_progress)
        a = record.arrays()
        columns["t"] = a["t"]
        columns[f"chi_tot_{condition}"] = metrics.chi_tot(a["chi_hat"], a["chi_true"])
        columns[f"force_x_{condition}"] = a["f_m"][:, 0]
        columns[f"force_y_{condition}"] = a["f_m"][:, 1]
        columns[f"x_{condition}"] = a["uav_xy"][:, 0]
        columns[f"y_{condition}"] = a["uav_xy"][:, 1]
        columns[f"speed_{condition}"] = np.linalg.norm(a["v_s"], axis=1)
        columns[f"direction_quality_{condition}"] = metrics.direction_quality(
            features, a["uav_xy"], a["v_s"], config.uav.altitude)
    return columns


def summarise(per_seed: list[dict[str, np.ndarray]]) -> dict:
    ise = {c: [metrics.integral(cols["t"], cols[f"chi_tot_{c}"]) for cols in per_seed]
           for c in CONDITIONS}
    quality = {c: [float(np.nanmean(cols[f"direction_quality_{c}"])) for cols in per_seed]
               for c in CONDITIONS}
    summary: dict = {"seeds": len(per_seed)}
    for c in CONDITIONS:
        summary[c] = {"median_ise_chi_tot": float(np.median(ise[c])), "ise_chi_tot": ise[c],
                      "median_direction_quality": float(np.median(quality[c])),
                      "direction_quality": quality[c]}
    summary["wins"] = int(sum(on < off for on, off in
                              zip(ise["feedback_on"], ise["feedback_off"], strict=True)))
    summary["direction_wins"] = int(sum(
        on > off for on, off in zip(quality["feedback_on"], quality["feedback_off"],
                                    strict=True)))
    return summary


def plot(per_seed: list[dict[str, np.ndarray]], out: Path) -> None:
    t = per_seed[0]["t"]
    styles = {"feedback_on": ("tab:blue", "with force feedback"),
              "feedback_off": ("tab:red", "without force feedback")}
    fig, ax = plt.subplots(figsize=(7, 4))
    for c, (color, label) in styles.items():
        y = np.array([cols[f"chi_tot_{c}"] for cols in per_seed])
        plot_median_band(ax, t, y, color, label)
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("chi_tot [1/m^2]")
    ax.set_title(f"Fig. 4: chi_tot, {N_FEATURES} features, {len(per_seed)} seeds (IQR shaded)")
    ax.legend()
    save_figure(fig, out / "fig4_chi_tot.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    cols = per_seed[0]
    ax.plot(t, cols["force_x_feedback_on"], label="F_m x (east)")
    ax.plot(t, cols["force_y_feedback_on"], label="F_m y (north)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force [N]")
    ax.set_title("Fig. 5: force fed back to the operator, seed 0")
    ax.legend()
    save_figure(fig, out / "fig5_force_seed0.png")


def run(
    seeds: int,
    out: Path,
    progress: bool = True,
    duration_s: float = DURATION_S,
    arm: ArmParams | None = None,
) -> dict:
    arm = ArmParams() if arm is None else arm

    def finish(per_seed: list[dict[str, np.ndarray]]) -> dict:
        plot(per_seed, out)
        return {**summarise(per_seed), "operator_acceptance": arm.acceptance}

    return run_seeds(
        "fig4", seeds, len(CONDITIONS), out, progress,
        run_seed=lambda seed, bar: run_seed(seed, duration_s, bar, arm),
        write_seed=lambda folder, seed, cols: write_csv(folder / f"fig4_seed{seed}.csv", cols),
        finish=finish,
    )
