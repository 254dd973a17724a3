"""The exploration of the paper's video: 225 features over a 140 m square, only a fraction in
view, the feature list L of Sec. V with re-initialisation (Alg. 2).

The operator flies a lawnmower tour east-west and then north-south over the area, so features
leave the view and come back. The same session is run twice per seed: with re-initialisation
from neighbours (16) when at least N of them are tracked, and a GPS-only baseline that always
re-initialises from the GPS. Reported: how many re-initialisations each way, the relative chi
error just after re-entry, and the final world-frame map: its RMSE and NEES (e^T Sigma^-1 e / 3
averaged over the mapped features, 1 for an honest covariance), against the map referenced by
each raw GPS fix (`gps_only_rmse_m`: every image's camera-frame estimates placed with the last
GPS fix dead-reckoned with the measured velocity and fused in information form, the map before
the navigation filter), built alongside in the same run.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from activeteleop.services.estimator.feature_map import (
    FeatureMap,
    MapConfig,
    cartesian_estimate,
    information_mean,
    world_observation,
)
from activeteleop.services.estimator.navigation import DeadReckoning
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
from activeteleop.services.operator.arm import ArmParams, HumanArm, WaypointIntention
from activeteleop.services.runtime.session import SessionConfig, SessionRecord, TeleopSession
from activeteleop.services.uav_sim import world
from activeteleop.tools.experiments import metrics
from activeteleop.tools.experiments.output import Progress, run_seeds, save_figure, write_csv

CONDITIONS = ("neighbours", "gps_only")
TITLES = {"neighbours": "re-initialised from neighbours (16)",
          "gps_only": "re-initialised from the GPS only"}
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


class GpsReferencedMap:
    """The map referenced by each raw GPS fix (module doc), for features 0..n-1."""

    def __init__(self, n_features: int) -> None:
        self.info = np.zeros((n_features, 3, 3))
        self.eta = np.zeros((n_features, 3))
        self.seen = np.zeros(n_features, dtype=bool)

    def add(self, fmap: FeatureMap, ids: np.ndarray, position: np.ndarray,
            position_cov: np.ndarray) -> None:
        """Fuse the camera-frame estimates of the features in one image."""
        if ids.size == 0:
            return
        info, eta = world_observation(*cartesian_estimate(*fmap.camera_estimate(ids)),
                                      position, position_cov)
        self.info[ids] += info
        self.eta[ids] += eta
        self.seen[ids] = True

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ids = np.flatnonzero(self.seen)
        return ids, *information_mean(self.info[ids], self.eta[ids])


class ExploreEstimator(EstimatorNode):
    """The estimator node, with the GPS-referenced map built from the same estimates and the
    raw GPS fixes dead-reckoned with the measured velocity."""

    def __init__(self, config: EstimatorConfig, n_features: int) -> None:
        super().__init__(config)
        self.gps_map = GpsReferencedMap(n_features)
        self.reference = DeadReckoning(config.velocity_cov, config.gps_cov)

    def on_velocity(self, t: float, v_world: np.ndarray) -> None:
        super().on_velocity(t, v_world)
        self.reference.velocity(t, v_world)

    def on_gps(self, t: float, position: np.ndarray) -> None:
        super().on_gps(t, position)
        self.reference.gps(t, position)

    def on_frame(self, t: float, feature_ids: np.ndarray, bearings: np.ndarray):
        out = super().on_frame(t, feature_ids, bearings)
        self.gps_map.add(self.map, np.asarray(feature_ids), *self.reference.estimate())
        return out


def map_nees(p: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> float:
    """Mean over the features of e^T Sigma^-1 e / 3 (1 for a consistent map)."""
    e = p - truth
    return float(np.mean(np.einsum("ni,ni->n", e, np.linalg.solve(cov, e[:, :, None])[..., 0])
                         / 3.0))


def map_figures(ids: np.ndarray, p: np.ndarray, cov: np.ndarray, features: np.ndarray) -> dict:
    return {"ids": ids, "map": p, "map_rmse_m": metrics.rmse(p, features[ids]),
            "map_nees": map_nees(p, cov, features[ids])}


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
        estimator = ExploreEstimator(config.estimator, len(features))
        session.estimator = estimator
        with progress.run() as on_progress:
            record = session.run(on_progress)
        result[condition] = {"record": record,
                             **map_figures(*estimator.map.world_estimate(), features),
                             "gps_referenced": map_figures(*estimator.gps_map.estimate(),
                                                           features),
                             "counts": dict(estimator.map.reinit_counts)}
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
    nees = [m["map_nees"] for m in main]
    gps_rmse = [m["gps_referenced"]["map_rmse_m"] for m in main]
    gps_nees = [m["gps_referenced"]["map_nees"] for m in main]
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
        "map_nees": median(nees),
        "gps_only_rmse_m": median(gps_rmse),
        "gps_only_nees": median(gps_nees),
        "reinit_gps_only_baseline_map_rmse_m": median(base_rmse),
        "map_rmse_m_per_seed": map_rmse,
        "map_nees_per_seed": nees,
        "gps_only_rmse_m_per_seed": gps_rmse,
        "gps_only_nees_per_seed": gps_nees,
        "mapped_features": [int(m["ids"].size) for m in main],
        "note": "reentry errors are medians of |chi_hat - chi|/chi right after the "
                "re-initialisation and the first update; counts are totals over seeds; "
                "map figures are medians over seeds; gps_only_* is the map referenced by "
                "each raw GPS fix in the neighbours run",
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
        ax.set_title(f"{TITLES[condition]}: map RMSE {run['map_rmse_m']:.2f} m, NEES "
                     f"{run['map_nees']:.2f} (seed 0)", fontsize=9)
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
