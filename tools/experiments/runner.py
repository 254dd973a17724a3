"""Dispatch of `activeteleop experiment NAME` and the printed summary tables."""

from __future__ import annotations

import importlib
from pathlib import Path

from activeteleop.services.operator.arm import ArmParams

#: Experiments in which the simulated operator holds the stylus (fig3 releases it).
HELD_STYLUS = ("fig4", "explore", "delay", "fleet")


def run_experiment(
    name: str, seeds: int, out: Path, progress: bool = True, acceptance: float | None = None,
    delays_ms: tuple[float, ...] | None = None, sizes: tuple[int, ...] | None = None,
    warmup_s: float | None = None,
) -> dict:
    """Run one experiment; `acceptance` overrides the simulated operator's ArmParams.acceptance."""
    if seeds < 1:
        raise ValueError("--seeds must be at least 1")
    module = importlib.import_module(f"activeteleop.tools.experiments.{name}")
    out.mkdir(parents=True, exist_ok=True)
    kwargs = {}
    if acceptance is not None and name in HELD_STYLUS:
        kwargs["arm"] = ArmParams(acceptance=acceptance)
    if delays_ms is not None:
        if name != "delay":
            raise ValueError("--delays is for the delay experiment")
        kwargs["delays_ms"] = delays_ms
    if sizes is not None:
        if name != "fleet":
            raise ValueError("--uavs is for the fleet experiment")
        kwargs["sizes"] = sizes
    if warmup_s is not None:
        if name != "fleet":
            raise ValueError("--warmup is for the fleet experiment")
        kwargs["warmup_s"] = warmup_s
    return module.run(seeds=seeds, out=out, progress=progress, **kwargs)


def _row(cells: list) -> str:
    return " | ".join(f"{c:>14}" if not isinstance(c, float) else f"{c:>14.4g}" for c in cells)


def summary_table(name: str, summary: dict) -> str:
    lines = []
    if name == "fig3":
        seeds = summary["seeds"]
        lines.append(_row(["condition", "converged", "first < 5% s", "stays < 5% s",
                           "ISE 0-10 s"]))
        for c in ("k_plus", "k_minus", "autopilot"):
            s = summary[c]
            lines.append(_row([c, f"{s['converged']}/{seeds}", s["median_first_passage_s"],
                               s["median_convergence_s"], s["median_ise"]]))
        for metric, p in summary["paired"].items():
            ratio = ""
            if "median_ratio" in p:
                lo, hi = p["ratio_ci95"]
                ratio = f", median ratio {p['median_ratio']:.2f} (95 % CI {lo:.2f}-{hi:.2f})"
            lines.append(f"k=+1 better than k=-1 on {metric}: {p['wins']}/{seeds} seeds "
                         f"({p['losses']} worse), sign test p = {p['sign_test_p']:.2g}{ratio}")
    elif name == "fig4":
        lines.append(_row(["protocol", "acceptance", "ISE wins", "sign p", "ISE ratio",
                           "ratio 95% CI", "t10 on/off s", "chi_tot 3s", "path on/off m"]))
        for protocol, entry in summary["protocols"].items():
            for acceptance, c in entry["acceptance"].items():
                on, off = c["feedback_on"], c["feedback_off"]
                lo, hi = c["ratio_ci95"]
                lines.append(_row([
                    protocol, acceptance, f"{c['wins']}/{c['seeds']}", c["sign_test_p"],
                    c["median_ise_ratio"], f"{lo:.2f}-{hi:.2f}",
                    f"{on['median_t10_s']:.1f}/{off['median_t10_s']:.1f}",
                    c["chi_tot_3s_ratio"],
                    f"{on['median_path_m']:.1f}/{off['median_path_m']:.1f}"]))
        head = summary["headline"]
        lines.append(f"headline ({head['protocol']}, acceptance {head['acceptance']:g}): "
                     f"feedback on had the lower ISE in {summary['wins']}/{summary['seeds']} "
                     f"seeds, sign test p = {summary['sign_test_p']:.2g}")
    elif name == "hover":
        lines.append(_row(["condition", "conv |e| p95 %", "unconv drift %", "conv NEES"]))
        for c in ("navigation", "measured"):
            s = summary[c]
            lines.append(_row([c, s["converged_abs_err_pct_p95"],
                               s["unconverged_drift_pct_median"], s["converged_nees_mean"]]))
        lo, hi = summary["converged_nees_band95"]
        lines.append(f"NEES 95 % band over {summary['seeds']} seeds: [{lo:.3f}, {hi:.3f}]")
    elif name == "delay":
        lines.append(_row(["delay ms", "condition", "violation", "median ISE", "speed-up"]))
        for d in summary["delays_ms"]:
            for c in ("no_tank", "tank", "reproject", "feedback_off"):
                e = summary[str(d)][c]
                lines.append(_row([str(d), c, e["energy_violation_j"], e["median_ise_chi_tot"],
                                   e["speedup"]]))
    elif name == "fleet":
        lines.append(_row(["UAVs", "90 % mapped s", "speed-up", "map RMSE m", "map NEES",
                           "own RMSE m", "shared", "slot error m", "|E_c| J", "reached"]))
        for n in summary["sizes"]:
            e = summary["fleet"][str(n)]
            lines.append(_row([str(n), e["median_time_to_90pct_s"], e.get("speedup_vs_1", ""),
                               e["median_map_rmse_m"], e["median_map_nees"],
                               e["median_vehicle_map_rmse_m"], e["median_shared_features"],
                               e["max_formation_error_m"], e["max_abs_energy_coupling_j"],
                               f"{e['reached_90pct']}/{summary['seeds']}"]))
    else:
        keys = ("reinit_neighbours", "reinit_gps", "reentry_error_neighbours", "reentry_error_gps",
                "map_rmse_m", "map_nees", "gps_only_rmse_m", "gps_only_nees",
                "reinit_gps_only_baseline_map_rmse_m")
        for k in keys:
            lines.append(_row([k, float(summary[k])]))
    return "\n".join(lines)
