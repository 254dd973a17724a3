"""Delayed links: the energy balance at the master port with and without the energy tank, and
how much of the estimation speed-up is left (issue 6).

Per seed, the fig4 set-up (25 features in view, the simulated operator exploring; the same
features and intended path in every condition) at each round-trip delay D, through an
impaired link each way (runtime/link.py, `round_trip`): D/2 one way, jitter uniform in
[0, jitter_fraction * D/2], `loss` of the messages lost, FIFO (no reordering). The master's
force time-out becomes 0.2 s plus the one-way delay and jitter, or no force would ever be fresh
at 500 ms and more. Conditions:

- ``no_tank``: F_a applied as received (reproject off: the paper's scheme, which relies on a
  negligible delay);
- ``tank``: the same with the master-side energy tank (services/master/tank.py);
- ``reproject``: the master's default, F_a re-projected on the null space of the current v_s at
  every 1 kHz tick (a passivation of its own: F_m^T r_m = 0 whatever the delay, up to the
  zero-order hold), no tank;
- ``feedback_off``: no force, the reference for the speed-up.

Per run: the energy violation (max over the run of the energy the coupling delivered into the
master minus what the tank made available, 0 without a tank available; 0 when never positive)
and the ISE of chi_tot. summary.json: for each delay (the key is the delay in ms as a string),
each condition with ``energy_violation_j`` (the largest over the seeds; the port's energy
unit, N m s, r_m being in metres), ``median_energy_violation_j``, ``median_ise_chi_tot`` and
``speedup`` (median over seeds of ISE feedback_off / ISE condition).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from activeteleop.services.master.node import MasterConfig
from activeteleop.services.master.tank import TankConfig
from activeteleop.services.operator.arm import ArmParams, HumanArm, WanderIntention
from activeteleop.services.runtime.link import round_trip
from activeteleop.services.runtime.session import SessionConfig, TeleopSession
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.tools.experiments import fig4, metrics
from activeteleop.tools.experiments.output import Progress, run_seeds, save_figure, write_csv

CONDITIONS = ("no_tank", "tank", "reproject", "feedback_off")
DELAYS_MS = (0, 50, 200, 500, 1000)
DURATION_S = 30.0
JITTER_FRACTION = 0.2
LOSS = 0.05


def session_config(condition: str, delay_ms: float, duration_s: float,
                   tank: TankConfig | None = None) -> SessionConfig:
    link = round_trip(delay_ms * 1e-3, JITTER_FRACTION * delay_ms * 1e-3, LOSS)
    master = MasterConfig(
        reproject=condition == "reproject",
        force_timeout_s=0.2 + link.delay_s + link.jitter_s,
        tank=(tank or TankConfig()) if condition == "tank" else None)
    return SessionConfig(duration_s=duration_s, camera=CameraConfig(always_in_view=True),
                         master=master, link=link, feedback=condition != "feedback_off")


def run_seed(seed: int, delays_ms: tuple[float, ...], duration_s: float, progress: Progress,
             arm: ArmParams) -> dict[str, np.ndarray]:
    rng = np.random.default_rng([4, seed])
    angle = rng.uniform(0.0, 2.0 * np.pi)
    centre = (fig4.CLUSTER_OFFSET_M * np.cos(angle), fig4.CLUSTER_OFFSET_M * np.sin(angle))
    features = world.feature_cluster(rng, fig4.N_FEATURES, fig4.CLUSTER_HALF_WIDTH_M, centre)
    intention_seed = int(rng.integers(2**31))
    columns: dict[str, np.ndarray] = {}
    for d in delays_ms:
        for condition in CONDITIONS:
            config = session_config(condition, d, duration_s)
            intention = WanderIntention(np.random.default_rng(intention_seed))
            operator = HumanArm(arm, intention, config.master.velocity_scale)
            session = TeleopSession(config, features, operator, seed)
            with progress.run() as on_progress:
                record = session.run(on_progress)
            a = record.arrays()
            tag = f"{condition}_{int(d)}ms"
            columns["t"] = a["t"]
            columns[f"chi_tot_{tag}"] = metrics.chi_tot(a["chi_hat"], a["chi_true"])
            columns[f"energy_{tag}"] = a["energy_coupling"]
            columns[f"available_{tag}"] = a["tank_available"]
            columns[f"tank_{tag}"] = a["tank_level"]
            columns[f"violation_{tag}"] = np.array([session.energy_violation])
    return columns


def summarise(per_seed: list[dict[str, np.ndarray]], delays_ms: tuple[float, ...]) -> dict:
    summary: dict = {"seeds": len(per_seed), "delays_ms": [int(d) for d in delays_ms],
                     "jitter_fraction": JITTER_FRACTION, "loss": LOSS,
                     "tank": TankConfig().__dict__}
    for d in delays_ms:
        entry: dict = {}
        ise = {c: np.array([metrics.integral(cols["t"], cols[f"chi_tot_{c}_{int(d)}ms"])
                            for cols in per_seed]) for c in CONDITIONS}
        for c in CONDITIONS:
            viol = np.array([float(cols[f"violation_{c}_{int(d)}ms"][0]) for cols in per_seed])
            entry[c] = {"energy_violation_j": float(viol.max()),
                        "median_energy_violation_j": float(np.median(viol)),
                        "median_ise_chi_tot": float(np.median(ise[c])),
                        "speedup": float(np.median(ise["feedback_off"] / ise[c])),
                        "ise_chi_tot": ise[c].tolist()}
        summary[str(int(d))] = entry
    return summary


def plot(per_seed: list[dict[str, np.ndarray]], summary: dict, out: Path) -> None:
    delays = summary["delays_ms"]
    styles = {"no_tank": ("tab:red", "no tank"), "tank": ("tab:blue", "tank"),
              "reproject": ("tab:green", "re-projection (default)"),
              "feedback_off": ("tab:gray", "feedback off")}
    x = np.arange(len(delays))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for c in ("no_tank", "tank", "reproject"):
        color, label = styles[c]
        v = [max(summary[str(d)][c]["energy_violation_j"], 1e-12) for d in delays]
        ax1.semilogy(x, v, "o-", color=color, label=label)
    ax1.set_xticks(x, [str(d) for d in delays])
    ax1.set_xlabel("round-trip delay [ms]")
    ax1.set_ylabel("energy violation [N m s] (1e-12 = none)")
    ax1.set_title("energy into the master beyond what was available")
    ax1.legend()
    for c, (color, label) in styles.items():
        ax2.plot(x, [summary[str(d)][c]["median_ise_chi_tot"] for d in delays], "o-",
                 color=color, label=label)
    ax2.set_xticks(x, [str(d) for d in delays])
    ax2.set_xlabel("round-trip delay [ms]")
    ax2.set_ylabel("median ISE of chi_tot")
    ax2.set_title(f"estimation, {summary['seeds']} seeds, jitter {JITTER_FRACTION:.0%}, "
                  f"loss {LOSS:.0%}")
    ax2.legend()
    save_figure(fig, out / "delay_summary.png")

    cols = per_seed[0]
    fig, axes = plt.subplots(1, len(delays), figsize=(3.2 * len(delays), 3.2), sharey=True)
    for ax, d in zip(np.atleast_1d(axes), delays, strict=True):
        for c in ("no_tank", "tank"):
            color, label = styles[c]
            ax.plot(cols["t"], cols[f"energy_{c}_{d}ms"], color=color, label=f"{label}: E_in")
        ax.plot(cols["t"], cols[f"available_tank_{d}ms"], "--", color="tab:blue",
                label="tank: available")
        ax.set_title(f"{d} ms")
        ax.set_xlabel("t [s]")
        ax.set_yscale("symlog", linthresh=1e-4)
    np.atleast_1d(axes)[0].set_ylabel("energy [N m s]")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    save_figure(fig, out / "delay_energy_seed0.png")


def run(seeds: int, out: Path, progress: bool = True, duration_s: float = DURATION_S,
        arm: ArmParams | None = None, delays_ms: tuple[float, ...] = DELAYS_MS) -> dict:
    arm = ArmParams() if arm is None else arm
    delays_ms = tuple(delays_ms)
    if any(d < 0 for d in delays_ms) or not delays_ms:
        raise ValueError("--delays: one or more round-trip delays >= 0 in ms")

    def finish(per_seed: list[dict[str, np.ndarray]]) -> dict:
        summary = {**summarise(per_seed, delays_ms), "operator_acceptance": arm.acceptance,
                   "duration_s": duration_s}
        plot(per_seed, summary, out)
        return summary

    def write_seed(folder: Path, seed: int, cols: dict) -> None:
        write_csv(folder / f"delay_seed{seed}.csv",
                  {k: v for k, v in cols.items() if v.shape == cols["t"].shape})

    return run_seeds("delay", seeds, len(CONDITIONS) * len(delays_ms), out, progress,
                     run_seed=lambda seed, bar: run_seed(seed, delays_ms, duration_s, bar, arm),
                     write_seed=write_seed, finish=finish)

