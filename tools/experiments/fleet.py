"""The fleet experiment (issue 16, beyond the paper): one operator flies a group of 1..n camera
UAVs over the 225-feature field of the exploration, in formation, and the vehicles' maps are
merged into one (services/fleet/session.py).

The group flies line abreast, 24 m apart across the track, and the operator steers its centre
along a lawnmower tour whose lanes put the vehicles over the six lanes y = -60, -36, ..., 60
(m) that one UAV flies one after the other: a fleet of n flies ceil(6 / n) passes of 130 m
instead of six. Each run starts at its first lane. The simulated operator is the exploration's
(HumanArm, WaypointIntention at 3 m/s, force feedback on), the UAVs track their commands with
the small tracking error that the navigation filter models, and every second the merged map is
scored: a feature counts as mapped when its fused world position is within 5 % of its depth
below the flight plane. Per fleet size: the time until 90 % of the features are mapped, the
final merged map's RMSE and NEES, and each vehicle's own map RMSE beside it.

The map's error is mostly the navigation filter's position error, which shrinks over the first
minutes of GPS (docs/models.md); a fleet that maps the field in a third of the time therefore
places its features with younger filters. `warmup_s` lets every vehicle's navigation filter run
on its GPS and velocity for that long before the operator starts the tour and the cameras (as
a crew waits for the GNSS solution to settle before a mapping flight); times are counted from
the start of the tour either way.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from activeteleop.services.fleet import formation
from activeteleop.services.fleet.session import FleetConfig, FleetRecord, FleetSession
from activeteleop.services.operator.arm import ArmParams, HumanArm, WaypointIntention
from activeteleop.services.runtime.session import SessionConfig
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.kinematics import UAVConfig
from activeteleop.tools.experiments import metrics
from activeteleop.tools.experiments.explore import map_figures
from activeteleop.tools.experiments.output import Progress, run_seeds, save_figure, write_csv

SPEED = 3.0
SPACING_M = 24.0
LANES_Y = tuple(-60.0 + SPACING_M * k for k in range(6))
LANE_X = (-65.0, 65.0)
TARGET_COVERAGE = 0.9
DEFAULT_SIZES = (1, 2, 3)


def centre_lanes(vehicles: int) -> list[float]:
    """The group centre's lanes: each pass puts the n vehicles over n consecutive single-UAV
    lanes; the last pass is moved back inside the field."""
    half_width = 0.5 * SPACING_M * (vehicles - 1)
    lanes = []
    for first in range(0, len(LANES_Y), vehicles):
        centre = LANES_Y[first] + half_width
        lanes.append(min(centre, LANES_Y[-1] - half_width))
    return lanes


def tour(vehicles: int) -> np.ndarray:
    """Waypoints (k, 2) of the group centre: the lanes east then west, alternately."""
    points = []
    for k, y in enumerate(centre_lanes(vehicles)):
        xs = LANE_X if k % 2 == 0 else LANE_X[::-1]
        points += [(xs[0], y), (xs[1], y)]
    return np.array(points)


def tour_duration(vehicles: int, speed: float = SPEED) -> float:
    """Time to fly the tour, with a margin: the simulated operator flies the lanes at about
    2.5 m/s of the intended 3 (the arm's compliance, the turns, the cue)."""
    return float(np.linalg.norm(np.diff(tour(vehicles), axis=0), axis=1).sum() / speed * 1.3
                 + 10.0)


class HoldThen:
    """The operator holds the stylus still until `start_s`, then follows `intention` with its
    clock started there."""

    def __init__(self, intention: WaypointIntention, start_s: float) -> None:
        self.intention = intention
        self.start_s = start_s

    def velocity(self, t: float, uav_xy: np.ndarray) -> np.ndarray:
        if t < self.start_s:
            return np.zeros(2)
        return self.intention.velocity(t - self.start_s, uav_xy)


def fleet_config(vehicles: int, duration_s: float, warmup_s: float = 0.0) -> FleetConfig:
    offsets = formation.line_abreast(vehicles, SPACING_M)
    waypoints = tour(vehicles)
    uav = UAVConfig(tracking_std=0.05, tracking_time_s=0.02)
    session = replace(SessionConfig(duration_s=duration_s), uav=uav)
    return FleetConfig(session=session, offsets=tuple(map(tuple, offsets)),
                       centre0=tuple(waypoints[0]), camera_start_s=warmup_s)


def run_fleet(vehicles: int, seed: int, duration_s: float, arm: ArmParams,
              progress: Progress, warmup_s: float = 0.0) -> dict:
    """One fleet size and seed: `duration_s` of tour after `warmup_s` of hover."""
    rng = np.random.default_rng([5, seed])
    features = world.jittered_grid(rng)
    config = fleet_config(vehicles, warmup_s + duration_s, warmup_s)
    intention = HoldThen(WaypointIntention(tour(vehicles)[1:], speed=SPEED, ramp_s=2.0),
                         warmup_s)
    operator = HumanArm(arm, intention, config.session.master.velocity_scale)
    session = FleetSession(config, features, operator, seed)
    with progress.run() as on_progress:
        record = session.run(on_progress)
    merged = session.merged_map()
    own = {vid: metrics.rmse(m.positions, features[m.ids])
           for vid, m in session.vehicle_maps().items()}
    return {"record": record, "features": features,
            **map_figures(merged.ids, merged.positions, merged.covariances, features),
            "warmup_s": warmup_s,
            "time_to_90pct_s": time_to_coverage(record, TARGET_COVERAGE) - warmup_s,
            "mapped_features": int(merged.ids.size),
            "final_coverage": record.coverage[-1] if record.coverage else 0.0,
            "vehicle_map_rmse_m": own,
            "shared_features": int(np.count_nonzero(merged.contributors.sum(axis=1) > 1)),
            "formation_error_m": formation_error(record, session.offsets),
            "energy_coupling_j": session.master.energy.coupling}


def formation_error(record: FleetRecord, offsets: np.ndarray) -> float:
    """The largest distance of a vehicle from its slot in the formation (m), over the images."""
    xy = np.asarray(record.vehicles_xy)
    slots = xy.mean(axis=1, keepdims=True) + (offsets - offsets.mean(axis=0))[None]
    return float(np.linalg.norm(xy - slots, axis=2).max())


def time_to_coverage(record: FleetRecord, target: float) -> float:
    """The first map time (from the session's start) at which the coverage reached `target`
    (nan if never)."""
    for t, c in zip(record.map_t, record.coverage, strict=True):
        if c >= target:
            return float(t)
    return float("nan")


def _median(values: list[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.median(finite)) if finite else float("nan")


def summarise(per_seed: list[dict], sizes: tuple[int, ...]) -> dict:
    fleet: dict = {}
    for n in sizes:
        runs = [s[n] for s in per_seed]
        times = [r["time_to_90pct_s"] for r in runs]
        fleet[str(n)] = {
            "median_time_to_90pct_s": _median(times),
            "time_to_90pct_s_per_seed": times,
            "reached_90pct": int(sum(np.isfinite(t) for t in times)),
            "median_map_rmse_m": _median([r["map_rmse_m"] for r in runs]),
            "median_map_nees": _median([r["map_nees"] for r in runs]),
            "median_vehicle_map_rmse_m": _median([v for r in runs
                                                  for v in r["vehicle_map_rmse_m"].values()]),
            "median_final_coverage": _median([r["final_coverage"] for r in runs]),
            "median_shared_features": _median([r["shared_features"] for r in runs]),
            "max_formation_error_m": float(max(r["formation_error_m"] for r in runs)),
            "max_abs_energy_coupling_j": float(max(abs(r["energy_coupling_j"]) for r in runs)),
            "tour_duration_s": tour_duration(n),
        }
    summary = {"seeds": len(per_seed), "sizes": list(sizes), "fleet": fleet,
               "note": "mapped: fused world position within 5 % of the feature's depth below "
                       "the flight plane; times from the start of the first lane; medians "
                       "over seeds"}
    if 1 in sizes:
        base = fleet["1"]
        for n in sizes:
            entry = fleet[str(n)]
            entry["speedup_vs_1"] = base["median_time_to_90pct_s"] / \
                entry["median_time_to_90pct_s"]
            entry["rmse_ratio_vs_1"] = entry["median_map_rmse_m"] / base["median_map_rmse_m"]
    return summary


COLOURS = ("tab:gray", "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def plot(per_seed: list[dict], sizes: tuple[int, ...], out: Path) -> None:
    fig, (ax, ax_rmse) = plt.subplots(1, 2, figsize=(13, 4.5))
    for n, colour in zip(sizes, COLOURS, strict=False):
        for k, s in enumerate(per_seed):
            rec = s[n]["record"]
            t = np.asarray(rec.map_t) - s[n]["warmup_s"]
            label = f"{n} UAV{'s' if n > 1 else ''}" if k == 0 else None
            ax.plot(t, np.asarray(rec.coverage) * 100, color=colour, lw=1.0, alpha=0.8,
                    label=label)
            ax_rmse.plot(t, rec.map_rmse_m, color=colour, lw=1.0, alpha=0.8, label=label)
    ax.axhline(TARGET_COVERAGE * 100, color="k", lw=0.8, ls="--")
    ax.set_xlabel("time from the start of the tour [s]")
    ax.set_ylabel("features mapped within 5 % [%]")
    ax.set_title("Coverage of the 225-feature field by fleet size (every seed)")
    ax.legend(loc="lower right")
    ax_rmse.set_yscale("log")
    ax_rmse.set_xlabel("time from the start of the tour [s]")
    ax_rmse.set_ylabel("merged map RMSE over the features in it [m]")
    ax_rmse.set_title("The merged map's error")
    ax_rmse.legend(loc="upper right")
    save_figure(fig, out / "fleet_coverage.png")

    s0 = per_seed[0]
    fig, axes = plt.subplots(1, len(sizes), figsize=(5 * len(sizes), 5), squeeze=False)
    for ax, n in zip(axes[0], sizes, strict=True):
        run = s0[n]
        xy = np.asarray(run["record"].vehicles_xy)
        features = run["features"]
        for i in range(xy.shape[1]):
            ax.plot(xy[:, i, 0], xy[:, i, 1], lw=0.8, color=COLOURS[(i + 1) % len(COLOURS)])
        ax.scatter(features[:, 0], features[:, 1], s=10, facecolors="none", edgecolors="k")
        ax.scatter(run["map"][:, 0], run["map"][:, 1], s=6, color="tab:blue")
        ax.set_aspect("equal")
        ax.set_title(f"{n} UAV{'s' if n > 1 else ''}: 90 % at {run['time_to_90pct_s']:.0f} s, "
                     f"RMSE {run['map_rmse_m']:.2f} m (seed 0)", fontsize=9)
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
    save_figure(fig, out / "fleet_paths_seed0.png")


def write_seed_csv(out: Path, seed: int, result: dict) -> None:
    for n, run in result.items():
        rec = run["record"]
        write_csv(out / f"fleet_seed{seed}_{n}uav.csv", {
            "t": np.asarray(rec.map_t) - run["warmup_s"], "coverage": rec.coverage,
            "map_rmse_m": rec.map_rmse_m})


def run(
    seeds: int,
    out: Path,
    progress: bool = True,
    sizes: tuple[int, ...] = DEFAULT_SIZES,
    arm: ArmParams | None = None,
    duration_s: float | None = None,
    warmup_s: float = 0.0,
) -> dict:
    arm = ArmParams() if arm is None else arm
    sizes = tuple(sorted(set(sizes)))
    if not sizes or min(sizes) < 1:
        raise ValueError("--uavs: fleet sizes must be integers >= 1")
    if not warmup_s >= 0:
        raise ValueError(f"--warmup must be >= 0 s, got {warmup_s}")

    def run_seed(seed: int, bar: Progress) -> dict:
        return {n: run_fleet(n, seed, tour_duration(n) if duration_s is None else duration_s,
                             arm, bar, warmup_s) for n in sizes}

    def finish(per_seed: list[dict]) -> dict:
        summary = summarise(per_seed, sizes)
        summary["operator_acceptance"] = arm.acceptance
        summary["warmup_s"] = warmup_s
        plot(per_seed, sizes, out)
        return summary

    return run_seeds("fleet", seeds, len(sizes), out, progress, run_seed=run_seed,
                     write_seed=write_seed_csv, finish=finish)
