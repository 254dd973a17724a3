"""Fig. 4 and 5: 25 features always in view, the simulated operator flying, with the force
feedback on against off, paired over seeds.

Per seed the features are drawn once: they lie in a 20 m square whose centre is 25 m from the
start in a random direction (a cluster of interest beside the UAV, heights in [0, 15.5] m), and
are all in view (the paper's assumption). The operator holds the stylus with the compliant arm
of `ArmParams` and follows one of two plans, which never see the force, so that only the force
differs between the paired runs:
- `approach` (the default): head for the cluster at 1 m/s after a 1 s ramp from hover
  (`WaypointIntention` with the cluster's centre as its one waypoint), a natural heading and
  the worst one for estimation;
- `wander`: a smooth random wander from hover (`WanderIntention`, 5 s ramp), the earlier
  protocol, whose random heading already excites the features half as well as the best one.
The operator's acceptance of the cue (how far they let it turn their heading) is swept.

Metrics per run: t10, the time after which chi_tot stays below 10 % of chi_tot(0); chi_tot at
3 s; the ISE, the integral of chi_tot over the run; the path length; the mean direction quality
(metrics.direction_quality). Per protocol and acceptance, feedback on against off: wins and the
two-sided sign test p of the ISE (and of t10), the bootstrap 95 % interval of the median ISE
ratio on/off, and the median ratio of chi_tot at 3 s.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from activeteleop.services.operator.arm import (
    ArmParams,
    HumanArm,
    Intention,
    WanderIntention,
    WaypointIntention,
)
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

CONDITIONS = ("feedback_on", "feedback_off")
PROTOCOLS = ("approach", "wander")
ACCEPTANCES = (0.0, 0.5, 1.0)
#: The protocol and acceptance the top-level summary keys describe.
HEADLINE = ("approach", 0.5)
DURATION_S = 30.0
N_FEATURES = 25
CLUSTER_OFFSET_M = 25.0
CLUSTER_HALF_WIDTH_M = 10.0
APPROACH_SPEED = 1.0
APPROACH_RAMP_S = 1.0
T10_FRACTION = 0.1
CHI_TOT_AT_S = 3.0


def _intention(protocol: str, centre: np.ndarray, intention_seed: int) -> Intention:
    if protocol == "approach":
        return WaypointIntention([centre], APPROACH_SPEED, ramp_s=APPROACH_RAMP_S)
    return WanderIntention(np.random.default_rng(intention_seed))


def run_label(protocol: str, acceptance: float, condition: str) -> str:
    return f"{protocol}_a{acceptance:g}_{condition}"


def run_seed(seed: int, duration_s: float, progress: Progress,
             protocols: tuple[str, ...], acceptances: tuple[float, ...],
             arm: ArmParams) -> dict[str, np.ndarray]:
    rng = np.random.default_rng([4, seed])
    angle = rng.uniform(0.0, 2.0 * np.pi)
    centre = CLUSTER_OFFSET_M * np.array([np.cos(angle), np.sin(angle)])
    features = world.feature_cluster(rng, N_FEATURES, CLUSTER_HALF_WIDTH_M, tuple(centre))
    intention_seed = int(rng.integers(2**31))
    base = SessionConfig(duration_s=duration_s, camera=CameraConfig(always_in_view=True))
    columns: dict[str, np.ndarray] = {}
    for protocol in protocols:
        for acceptance in acceptances:
            for condition in CONDITIONS:
                config = replace(base, feedback=condition == "feedback_on")
                operator = HumanArm(replace(arm, acceptance=acceptance),
                                    _intention(protocol, centre, intention_seed),
                                    config.master.velocity_scale)
                with progress.run() as on_progress:
                    record = TeleopSession(config, features, operator, seed).run(on_progress)
                a = record.arrays()
                label = run_label(protocol, acceptance, condition)
                columns["t"] = a["t"]
                columns[f"{label}_chi_tot"] = metrics.chi_tot(a["chi_hat"], a["chi_true"])
                columns[f"{label}_force_x"] = a["f_m"][:, 0]
                columns[f"{label}_force_y"] = a["f_m"][:, 1]
                columns[f"{label}_x"] = a["uav_xy"][:, 0]
                columns[f"{label}_y"] = a["uav_xy"][:, 1]
                columns[f"{label}_speed"] = np.linalg.norm(a["v_s"], axis=1)
                columns[f"{label}_direction_quality"] = metrics.direction_quality(
                    features, a["uav_xy"], a["v_s"], config.uav.altitude)
    return columns


def run_metrics(cols: dict[str, np.ndarray], label: str, duration_s: float) -> dict[str, float]:
    """t10, chi_tot at 3 s, ISE, path length and mean direction quality of one run."""
    t, chi_tot = cols["t"], cols[f"{label}_chi_tot"]
    path = np.column_stack([cols[f"{label}_x"], cols[f"{label}_y"]])
    return {
        "t10_s": metrics.convergence_time(t, chi_tot / chi_tot[0], duration_s, T10_FRACTION),
        "chi_tot_3s": float(np.interp(CHI_TOT_AT_S, t, chi_tot)),
        "ise_chi_tot": metrics.integral(t, chi_tot),
        "path_m": float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
        "direction_quality": float(np.nanmean(cols[f"{label}_direction_quality"])),
    }


def compare(per_seed: list[dict[str, np.ndarray]], protocol: str, acceptance: float,
            duration_s: float, rng: np.random.Generator) -> dict:
    """Feedback on against off for one protocol and acceptance, paired over seeds."""
    runs = {c: [run_metrics(cols, run_label(protocol, acceptance, c), duration_s)
                for cols in per_seed] for c in CONDITIONS}
    values = {c: {k: np.array([r[k] for r in runs[c]]) for k in runs[c][0]} for c in CONDITIONS}
    on, off = values["feedback_on"], values["feedback_off"]
    out: dict = {"seeds": len(per_seed)}
    for c in CONDITIONS:
        v = values[c]
        out[c] = {"median_t10_s": float(np.median(v["t10_s"])),
                  "median_ise_chi_tot": float(np.median(v["ise_chi_tot"])),
                  "median_path_m": float(np.median(v["path_m"])),
                  "median_direction_quality": float(np.median(v["direction_quality"])),
                  "t10_s": v["t10_s"].tolist(), "ise_chi_tot": v["ise_chi_tot"].tolist(),
                  "path_m": v["path_m"].tolist(),
                  "direction_quality": v["direction_quality"].tolist()}
    out["wins"] = int(np.sum(on["ise_chi_tot"] < off["ise_chi_tot"]))
    out["sign_test_p"] = metrics.sign_test_p(on["ise_chi_tot"], off["ise_chi_tot"])
    out["median_ise_ratio"] = float(np.median(on["ise_chi_tot"] / off["ise_chi_tot"]))
    out["ratio_ci95"] = metrics.bootstrap_median_ratio_ci(on["ise_chi_tot"],
                                                          off["ise_chi_tot"], rng)
    out["t10_wins"] = int(np.sum(on["t10_s"] < off["t10_s"]))
    out["t10_sign_test_p"] = metrics.sign_test_p(on["t10_s"], off["t10_s"])
    out["chi_tot_3s_ratio"] = float(np.median(on["chi_tot_3s"] / off["chi_tot_3s"]))
    out["direction_wins"] = int(np.sum(on["direction_quality"] > off["direction_quality"]))
    return out


def summarise(per_seed: list[dict[str, np.ndarray]], duration_s: float,
              protocols: tuple[str, ...], acceptances: tuple[float, ...]) -> dict:
    rng = np.random.default_rng(2017)
    summary: dict = {"seeds": len(per_seed), "duration_s": duration_s, "protocols": {}}
    for protocol in protocols:
        summary["protocols"][protocol] = {"acceptance": {
            f"{a:g}": compare(per_seed, protocol, a, duration_s, rng) for a in acceptances}}
    protocol, acceptance = HEADLINE
    if protocol not in protocols or acceptance not in acceptances:
        protocol, acceptance = protocols[0], acceptances[len(acceptances) // 2]
    headline = summary["protocols"][protocol]["acceptance"][f"{acceptance:g}"]
    summary["headline"] = {"protocol": protocol, "acceptance": acceptance}
    for key in ("feedback_on", "feedback_off", "wins", "direction_wins", "sign_test_p",
                "ratio_ci95"):
        summary[key] = headline[key]
    summary["operator_acceptance"] = acceptance
    return summary


def plot(per_seed: list[dict[str, np.ndarray]], out: Path, protocols: tuple[str, ...],
         acceptances: tuple[float, ...], headline: tuple[str, float]) -> None:
    t = per_seed[0]["t"]
    styles = {"feedback_on": ("tab:blue", "with force feedback"),
              "feedback_off": ("tab:red", "without force feedback")}
    protocol, acceptance = headline
    fig, ax = plt.subplots(figsize=(7, 4))
    for c, (color, label) in styles.items():
        y = np.array([cols[f"{run_label(protocol, acceptance, c)}_chi_tot"] for cols in per_seed])
        plot_median_band(ax, t, y, color, label)
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("chi_tot [1/m^2]")
    ax.set_title(f"Fig. 4: chi_tot, {N_FEATURES} features, {protocol}, acceptance "
                 f"{acceptance:g}, {len(per_seed)} seeds (IQR shaded)", fontsize=9)
    ax.legend()
    save_figure(fig, out / "fig4_chi_tot.png")

    fig, axes = plt.subplots(len(protocols), len(acceptances), squeeze=False, sharex=True,
                             sharey=True, figsize=(3.6 * len(acceptances), 3.0 * len(protocols)))
    for row, p in enumerate(protocols):
        for col, a in enumerate(acceptances):
            ax = axes[row, col]
            for c, (color, label) in styles.items():
                y = np.array([cols[f"{run_label(p, a, c)}_chi_tot"] for cols in per_seed])
                plot_median_band(ax, t, y, color, label)
            ax.set_yscale("log")
            ax.set_title(f"{p}, acceptance {a:g}", fontsize=9)
            if row == len(protocols) - 1:
                ax.set_xlabel("time [s]")
            if col == 0:
                ax.set_ylabel("chi_tot [1/m^2]")
    axes[0, 0].legend(fontsize=7)
    save_figure(fig, out / "fig4_conditions.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    cols = per_seed[0]
    label = run_label(protocol, acceptance, "feedback_on")
    ax.plot(t, cols[f"{label}_force_x"], label="F_m x (east)")
    ax.plot(t, cols[f"{label}_force_y"], label="F_m y (north)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force [N]")
    ax.set_title(f"Fig. 5: force fed back to the operator, seed 0, {protocol}")
    ax.legend()
    save_figure(fig, out / "fig5_force_seed0.png")


def run(
    seeds: int,
    out: Path,
    progress: bool = True,
    duration_s: float = DURATION_S,
    arm: ArmParams | None = None,
    protocols: tuple[str, ...] = PROTOCOLS,
    acceptances: tuple[float, ...] | None = None,
) -> dict:
    """`arm` given (the CLI's --acceptance): only its acceptance; else the sweep ACCEPTANCES."""
    if acceptances is None:
        acceptances = ACCEPTANCES if arm is None else (arm.acceptance,)
    arm = ArmParams() if arm is None else arm
    unknown = set(protocols) - set(PROTOCOLS)
    if unknown:
        raise ValueError(f"unknown fig4 protocol(s) {sorted(unknown)}; known: {PROTOCOLS}")

    def finish(per_seed: list[dict[str, np.ndarray]]) -> dict:
        summary = summarise(per_seed, duration_s, protocols, acceptances)
        headline = (summary["headline"]["protocol"], summary["headline"]["acceptance"])
        plot(per_seed, out, protocols, acceptances, headline)
        return summary

    runs_per_seed = len(CONDITIONS) * len(protocols) * len(acceptances)
    return run_seeds(
        "fig4", seeds, runs_per_seed, out, progress,
        run_seed=lambda seed, bar: run_seed(seed, duration_s, bar, protocols, acceptances, arm),
        finish=finish,
    )
