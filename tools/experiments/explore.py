"""The exploration of the paper's video: 225 features over a 140 m square, only a fraction in
view, the feature list L of Sec. V with re-initialisation (Alg. 2).

The operator flies a lawnmower tour east-west and then north-south over the area, so features
leave the view and come back. The same session is run twice per seed: with re-initialisation
from neighbours (16) when at least N of them are tracked, and a GPS-only baseline that always
re-initialises from the GPS. Reported: how many re-initialisations each way, the relative chi
error just after re-entry, and the final world-frame RMSE of the map.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from activeteleop.services.estimator.feature_map import MapConfig
from activeteleop.services.estimator.node import EstimatorConfig
from activeteleop.services.operator.arm import ArmParams, HumanArm, WaypointIntention
from activeteleop.services.runtime.session import SessionConfig, SessionRecord, TeleopSession
from activeteleop.services.uav_sim import world
from activeteleop.tools.experiments import metrics
from activeteleop.tools.experiments.output import Progress, run_seeds, save_figure, write_csv

CONDITIONS = ("neighbours", "gps_only")
SPEED = 3.0
TOUR = np.array([
    [-60, -50], [60, -50], [60, -10], [-60, -10], [-60, 30], [60, 30],
    [50, 60], [50, -60], [10, -60], [10, 60], [-30, 60], [-30, -60], [0, 0],
], dtype=float)


def tour_duration(speed: float = SPEED) -> float:
    """Time to fly the tour from the origin at the cruise speed, plus a margin."""
    path = np.vstack([[0.0, 0.0], TOUR])
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() / speed * 1.08)


def session_config(condition: str, duration_s: float) -> SessionConfig:
    estimator = EstimatorConfig(map=MapConfig(use_neighbours=condition == "neighbours"))
    return SessionConfig(duration_s=duration_s, estimator=estimator)


def final_map(session: TeleopSession) -> tuple[np.ndarray, np.ndarray]:
    """(ids, world positions) of the mapped features at the end of a run."""
    ids, p, _ = session.estimator.map.world_estimate()
    return ids, p


def run_seed(seed: int, duration_s: float, progress: Progress, arm: ArmParams) -> dict:
    rng = np.random.default_rng([5, seed])
    features = world.jittered_grid(rng)
    jitter = rng.uniform(-5.0, 5.0, TOUR.shape)
    result: dict = {"features": features}
    for condition in CONDITIONS:
        config = session_config(condition, duration_s)
        intention = WaypointIntention(TOUR + jitter, speed=SPEED)
        operator = HumanArm(arm, intention, config.master.velocity_scale)
        session = TeleopSession(config, features, operator, seed)
        with progress.run() as on_progress:
            record = session.run(on_progress)
        ids, p = final_map(session)
        result[condition] = {"record": record, "ids": ids, "map": p,
                             "map_rmse_m": metrics.rmse(p, features[ids]),
                             "counts": dict(session.estimator.map.reinit_counts)}
    return result


def reentry_errors(record: SessionRecord, method: str) -> list[float]:
    return [float(metrics.relative_chi_error(r.chi_hat, r.chi_true))
            for r in record.reentries if r.event.method == method]


def summarise(per_seed: list[dict]) -> dict:
    main = [s["neighbours"] for s in per_seed]
    base = [s["gps_only"] for s in per_seed]
    err_n = [e for m in main for e in reentry_errors(m["record"], "neighbours")]
    err_g = [e for m in main for e in reentry_errors(m["record"], "gps")]
    err_base = [e for b in base for e in reentry_errors(b["record"], "gps")]

    map_rmse = [m["map_rmse_m"] for m in main]
    base_rmse = [b["map_rmse_m"] for b in base]
    median = lambda v: float(np.median(v)) if len(v) else float("nan")  # noqa: E731
    return {
        "seeds": len(per_seed),
        "reinit_neighbours": int(sum(m["counts"]["neighbours"] for m in main)),
        "reinit_gps": int(sum(m["counts"]["gps"] for m in main)),
        "reentry_error_neighbours": median(err_n),
        "reentry_error_gps": median(err_g),
        "reentry_error_gps_only_baseline": median(err_base),
        "reinit_gps_only_baseline": int(sum(b["counts"]["gps"] for b in base)),
        "map_rmse_m": median(map_rmse),
        "gps_only_rmse_m": median(base_rmse),
        "map_rmse_m_per_seed": map_rmse,
        "gps_only_rmse_m_per_seed": base_rmse,
        "mapped_features": [int(m["ids"].size) for m in main],
        "note": "reentry errors are medians of |chi_hat - chi|/chi right after the "
                "re-initialisation and the first update; counts are totals over seeds",
    }


def plot(per_seed: list[dict], out: Path) -> None:
    s0 = per_seed[0]
    features = s0["features"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 6))
    for ax, condition in zip(axes, CONDITIONS, strict=True):
        run = s0[condition]
        xy = np.asarray(run["record"].uav_xy)
        ax.plot(xy[:, 0], xy[:, 1], color="tab:gray", lw=0.8, label="UAV path")
        ax.scatter(features[:, 0], features[:, 1], s=14, facecolors="none",
                   edgecolors="k", label="true features")
        ax.scatter(run["map"][:, 0], run["map"][:, 1], s=8, color="tab:blue", label="map")
        ax.set_aspect("equal")
        ax.set_title(f"{condition}: map RMSE {run['map_rmse_m']:.2f} m (seed 0)")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.legend(loc="upper right", fontsize=8)
    save_figure(fig, out / "explore_map_seed0.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    main = [s["neighbours"]["record"] for s in per_seed]
    data = [[e for r in main for e in reentry_errors(r, m)] for m in ("neighbours", "gps")]
    labels = [f"neighbours (16), n={len(data[0])}", f"GPS, n={len(data[1])}"]
    kept = [(d, lab) for d, lab in zip(data, labels, strict=True) if d]
    if kept:
        ax.boxplot([d for d, _ in kept], tick_labels=[lab for _, lab in kept], showfliers=False)
    ax.set_yscale("log")
    ax.set_ylabel("|chi_hat - chi| / chi right after re-entry")
    ax.set_title("Re-initialisation error by method")
    save_figure(fig, out / "explore_reentry_error.png")


def write_seed_csv(out: Path, seed: int, result: dict) -> None:
    for condition in CONDITIONS:
        rec = result[condition]["record"]
        a = rec.arrays()
        write_csv(out / f"explore_seed{seed}_{condition}.csv", {
            "t": a["t"], "x": a["uav_xy"][:, 0], "y": a["uav_xy"][:, 1],
            "in_view": a["in_view"].sum(axis=1),
            "chi_tot_in_view": np.nansum(np.where(a["in_view"],
                                                  (a["chi_hat"] - a["chi_true"]) ** 2, 0.0), 1),
        })


def run(
    seeds: int,
    out: Path,
    progress: bool = True,
    duration_s: float | None = None,
    arm: ArmParams | None = None,
) -> dict:
    duration_s = tour_duration() if duration_s is None else duration_s
    arm = ArmParams() if arm is None else arm

    def finish(per_seed: list[dict]) -> dict:
        summary = summarise(per_seed)
        summary["duration_s"] = duration_s
        summary["operator_acceptance"] = arm.acceptance
        plot(per_seed, out)
        return summary

    return run_seeds(
        "explore", seeds, len(CONDITIONS), out, progress,
        run_seed=lambda seed, bar: run_seed(seed, duration_s, bar, arm),
        write_seed=write_seed_csv,
        finish=finish,
    )
