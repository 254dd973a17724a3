"""The figures and numbers of a flight, drawn from its tables (tools.recording_tables).

tools.plot_mcap reads a recording into the tables and calls these: `activeteleop plot` and the
main job's report (`make run`, tools.main_job) are the same pipeline. `markdown` writes
report.md from the summary.

Definitions (all times on the bus clock, ``time.time_ns()``, one host):

- chi error of feature i at a FeatureMap: |chi_hat_i - chi_i| with chi_hat_i the map's inverse
  depth estimate and chi_i = 1 / |p_i - p_uav| the true inverse distance, p_i the true feature
  and p_uav the UavState closest in stamp to the map (tracked features only);
  chi_tot = sum of the chi errors over the tracked features (1/m). The map's world position
  error |p_hat_i - p_i| is reported too.
- image -> bearings and image -> force: Bearings and AssistiveForce arrival at the recorder
  minus their header stamp (the image's exposure stamp).
- force -> master: for each MasterState with a fresh force, the AssistiveForce (received within
  the master's 200 ms time-out before the state's stamp) whose F_a is closest to the applied
  F_m[:2] (the master re-projects F_a on the null space of v_s, so they are close, not equal);
  the first state that shows a force gives its applied time. Latency = that state's stamp minus
  the force's arrival at the recorder (so it includes the up-to-20 ms period of MasterState at
  50 Hz, an upper bound), and image -> applied = that stamp minus the image stamp. Recordings
  made before MasterState carried its force's stamps have only this matching.
- image -> force at the master and image -> applied (exact): the master's own stamps in
  MasterState, once per force it applied (`master_force_times`): the force's arrival at the
  master, and the tick that first applied it (within a 1 ms tick of the arrival), minus the
  force's stamp (its image's). A force replaced within one MasterState period (20 ms) is not
  seen. Unlike the arrival at the recorder (which runs at nice 10 in the shipped stacks, so
  its own wake-ups add to what it sees), these are the pilot's.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from activeteleop.tools.experiments.output import plt, save_figure

RECORD_DIR = "record"
FORCE_TIMEOUT_NS = 200_000_000


# ---- reading ----------------------------------------------------------------------------------
def read_table(path: Path) -> dict[str, np.ndarray]:
    """Columns of one CSV file: *_ns and seq as int64, source/service/key as str, the rest float."""
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, [])
        rows = list(reader)
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        values = [r[j] for r in rows if len(r) == len(header)]
        if name in ("source", "service", "key"):
            out[name] = np.array(values, dtype=str)
        elif name.endswith("_ns") or name in ("seq", "id", "drops"):
            out[name] = np.array([int(v) for v in values], dtype=np.int64)
        else:
            out[name] = np.array([float(v) for v in values], dtype=np.float64)
    return out


def read_record(record_dir: Path) -> dict[str, dict[str, np.ndarray]]:
    return {p.stem: read_table(p) for p in sorted(Path(record_dir).glob("*.csv"))}


# ---- figures ----------------------------------------------------------------------------------
def percentiles(values: np.ndarray) -> dict[str, Any]:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    return {"n": int(values.size), "p50_ms": float(np.percentile(values, 50)),
            "p99_ms": float(np.percentile(values, 99)), "max_ms": float(values.max())}


def chi_errors(rec: dict[str, dict[str, np.ndarray]], truth: np.ndarray) -> dict[str, np.ndarray]:
    """Per (map, tracked feature) rows: map stamp, id, chi error, position error; and per map:
    stamp, chi_tot, number tracked."""
    m, u = rec.get("map"), rec.get("uav_state")
    empty = {k: np.zeros(0) for k in ("stamp_ns", "id", "chi_err", "pos_err", "map_stamp_ns",
                                      "chi_tot", "n_tracked")}
    if m is None or u is None or m["stamp_ns"].size == 0 or u["stamp_ns"].size == 0:
        return empty
    order = np.argsort(u["stamp_ns"])
    u_stamp = u["stamp_ns"][order]
    u_pos = np.column_stack([u["x"], u["y"], u["z"]])[order]
    keep = (m["tracked"] > 0) & (m["id"] >= 0) & (m["id"] < len(truth))
    keep[keep] = np.isfinite(truth[m["id"][keep]]).all(axis=1)  # ids without a true position
    stamp, ids = m["stamp_ns"][keep], m["id"][keep]
    k = np.clip(np.searchsorted(u_stamp, stamp), 1, len(u_stamp) - 1) if len(u_stamp) > 1 \
        else np.zeros(len(stamp), dtype=int)
    if len(u_stamp) > 1:
        k = np.where(np.abs(u_stamp[k - 1] - stamp) <= np.abs(u_stamp[k] - stamp), k - 1, k)
    p_uav = u_pos[k]
    chi_true = 1.0 / np.linalg.norm(truth[ids] - p_uav, axis=1)
    chi_err = np.abs(m["chi"][keep] - chi_true)
    est = np.column_stack([m["x"], m["y"], m["z"]])[keep]
    pos_err = np.linalg.norm(est - truth[ids], axis=1)
    # maps are told apart by (source, seq): a restarted estimator starts its seq again at 0
    map_key = np.char.add(m["source"][keep], np.char.add("/", stamp.astype(str)))
    _, first, inv = np.unique(map_key, return_index=True, return_inverse=True)
    chi_tot = np.bincount(inv, weights=chi_err)
    n_tracked = np.bincount(inv)
    by_time = np.argsort(stamp[first])
    return {"stamp_ns": stamp, "id": ids, "chi_err": chi_err, "pos_err": pos_err,
            "map_stamp_ns": stamp[first][by_time], "chi_tot": chi_tot[by_time],
            "n_tracked": n_tracked[by_time]}


def force_to_master(rec: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The matching described in the module doc: per force applied, (force recv, image stamp,
    first state stamp showing it)."""
    f, s = rec.get("force"), rec.get("master_state")
    if f is None or s is None or f["recv_ns"].size == 0 or s["stamp_ns"].size == 0:
        return {"force_recv_ns": np.zeros(0), "image_ns": np.zeros(0), "applied_ns": np.zeros(0)}
    f_order = np.argsort(f["recv_ns"])
    f_recv, f_stamp = f["recv_ns"][f_order], f["stamp_ns"][f_order]
    f_val = np.column_stack([f["fa_x"], f["fa_y"]])[f_order]
    applied: dict[int, int] = {}
    for j in np.argsort(s["stamp_ns"]):
        fm = np.array([s["fm_x"][j], s["fm_y"][j]])
        t = s["stamp_ns"][j]
        if not s["fresh"][j] or not np.any(fm):
            continue
        lo, hi = np.searchsorted(f_recv, [t - FORCE_TIMEOUT_NS, t], side="right")
        if hi <= lo:
            continue
        cand = np.arange(lo, hi)
        best = int(cand[np.argmin(np.linalg.norm(f_val[cand] - fm, axis=1))])
        applied.setdefault(best, int(t))
    idx = np.array(sorted(applied), dtype=int)
    return {"force_recv_ns": f_recv[idx], "image_ns": f_stamp[idx],
            "applied_ns": np.array([applied[i] for i in idx], dtype=np.int64)}


def master_force_times(rec: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One row per force the master applied, from the stamps MasterState carries (the module
    doc): its stamp (its image's), its arrival at the master and the tick that first applied
    it, ns; empty for recordings without them."""
    s = rec.get("master_state")
    names = ("stamp_ns", "received_ns", "applied_ns")
    if s is None or "force_applied_ns" not in s or s["force_applied_ns"].size == 0:
        return {n: np.zeros(0, np.int64) for n in names}
    cols = np.column_stack([s[f"force_{n}"] for n in names])
    rows = np.unique(cols[(cols > 0).all(axis=1)], axis=0)
    return {n: rows[:, k] for k, n in enumerate(names)}


def rates(rec: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    """Per table: messages, rate (Hz over the span of arrivals) and header sequence gaps."""
    out = {}
    for name, t in rec.items():
        if name == "status" or "recv_ns" not in t:
            continue
        recv, seq, src = t["recv_ns"], t["seq"], t["source"]
        if name == "map":  # one row per feature: one message per (source, seq, stamp)
            _, first = np.unique(np.char.add(src, np.char.add("/", t["stamp_ns"].astype(str))),
                                 return_index=True)
            first = np.sort(first)
            recv, seq, src = recv[first], seq[first], src[first]
        n = int(recv.size)
        span = float(recv.max() - recv.min()) * 1e-9 if n > 1 else 0.0
        gaps = 0
        for s in np.unique(src):
            d = np.diff(seq[src == s].astype(np.int64))
            gaps += int(np.sum(d[d > 1] - 1))
        out[name] = {"messages": n, "rate_hz": (n - 1) / span if span > 0 else None,
                     "seq_gaps": gaps}
    return out


def drops(rec: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, int]]:
    """The last ServiceStatus of each service: drops by key."""
    st = rec.get("status")
    out: dict[str, dict[str, int]] = {}
    if st is None or st["recv_ns"].size == 0:
        return out
    for service in np.unique(st["service"]):
        sel = st["service"] == service
        last = st["recv_ns"][sel].max()
        rows = sel & (st["recv_ns"] == last)
        out[str(service)] = {str(k): int(n) for k, n in zip(st["key"][rows], st["drops"][rows],
                                                            strict=True) if k}
    return out


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def time_span(rec: dict[str, dict[str, np.ndarray]]) -> tuple[int, int]:
    """(first, last) receive time (ns) over every table of a record; (0, 0) if empty."""
    recv = [t["recv_ns"] for t in rec.values() if "recv_ns" in t and t["recv_ns"].size]
    if not recv:
        return 0, 0
    return int(min(r.min() for r in recv)), int(max(r.max() for r in recv))


def seconds_since(t0_ns: int) -> Callable[[np.ndarray], np.ndarray]:
    """ns stamps -> seconds since t0_ns, for the time axes."""
    return lambda ns: (np.asarray(ns, dtype=np.int64) - t0_ns) * 1e-9


def plot_chi_error(chi: dict[str, np.ndarray], sec: Callable, path: Path, note: str = "") -> None:
    """chi error of every feature over time (log scale when every error is positive)."""
    ids = np.unique(chi["id"])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i in ids:
        sel = chi["id"] == i
        ax.plot(sec(chi["stamp_ns"][sel]), chi["chi_err"][sel], lw=0.8)
    ax.set(xlabel="t (s)", ylabel=r"$|\hat\chi_i - \chi_i|$ (1/m)",
           title=f"chi error per feature ({ids.size} features){note}")
    if chi["chi_err"].size and np.all(chi["chi_err"] > 0):
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def plot_chi_tot(chi: dict[str, np.ndarray], sec: Callable, path: Path, note: str = "") -> None:
    """chi_tot over time, with the number of tracked features on a second axis."""
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(sec(chi["map_stamp_ns"]), chi["chi_tot"], color="k", label=r"$\chi_{tot}$")
    ax.set(xlabel="t (s)", ylabel=r"$\chi_{tot}$ (1/m)", title=f"chi_tot (tracked features){note}")
    ax2 = ax.twinx()
    ax2.plot(sec(chi["map_stamp_ns"]), chi["n_tracked"], color="tab:blue", lw=0.8, alpha=0.6)
    ax2.set_ylabel("tracked features", color="tab:blue")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def plot_force(rec: dict[str, dict[str, np.ndarray]], sec: Callable, path: Path) -> None:
    """|F_a| published by the estimator and |F_m| applied by the master over time."""
    f, ms = rec.get("force"), rec.get("master_state")
    fig, ax = plt.subplots(figsize=(8, 4))
    if f is not None and f["recv_ns"].size:
        ax.plot(sec(f["stamp_ns"]), np.hypot(f["fa_x"], f["fa_y"]), lw=0.8,
                label=r"$|F_a|$ (estimator)")
    if ms is not None and ms["stamp_ns"].size:
        ax.plot(sec(ms["stamp_ns"]), np.hypot(ms["fm_x"], ms["fm_y"]), lw=0.8, alpha=0.8,
                label=r"$|F_m|$ applied (master)")
    ax.set(xlabel="t (s)", ylabel="N", title="assistive force")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def last_map(rec: dict[str, dict[str, np.ndarray]]) -> np.ndarray | None:
    """(id, x, y) rows of the last FeatureMap of the record, None if there is none."""
    m = rec.get("map")
    if m is None or not m["stamp_ns"].size:
        return None
    last = m["stamp_ns"] == m["stamp_ns"].max()
    return np.column_stack([m["id"][last], m["x"][last], m["y"][last]])


def plot_path(rec: dict[str, dict[str, np.ndarray]], truth: np.ndarray | None, path: Path,
              note: str = "", truth_label: str = "true features") -> None:
    """The UAV path and the last map, over the true features (each estimate linked to its
    feature) when truth is given."""
    u, est = rec.get("uav_state"), last_map(rec)
    fig, ax = plt.subplots(figsize=(7, 7))
    if truth is not None:
        ax.scatter(truth[:, 0], truth[:, 1], marker="x", color="k", label=truth_label, zorder=3)
    if u is not None and u["x"].size:
        ax.plot(u["x"], u["y"], color="tab:green", lw=1.0, label="UAV path")
        ax.plot(u["x"][:1], u["y"][:1], "o", color="tab:green")
    if est is not None:
        ax.scatter(est[:, 1], est[:, 2], facecolors="none", edgecolors="tab:red",
                   label="estimated map (last)", zorder=4)
        if truth is not None:
            for i, x, y in est:
                if 0 <= int(i) < len(truth):
                    ax.plot([truth[int(i), 0], x], [truth[int(i), 1], y], color="tab:red",
                            lw=0.5)
    title = ("UAV path, map over the true features" if truth is not None
             else "UAV path and the last map (no truth)")
    ax.set(xlabel="east (m)", ylabel="north (m)", title=title + note)
    ax.set_aspect("equal", adjustable="datalim")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def plot_latency(lat_force: np.ndarray, lat_master: np.ndarray, lat_e2e: np.ndarray,
                 path: Path) -> None:
    """Histograms of the three latencies (ms) of the module doc."""
    fig, ax = plt.subplots(figsize=(8, 4))
    for values, label in ((lat_force, "image -> force at recorder"),
                          (lat_master, "force -> MasterState applied"),
                          (lat_e2e, "image -> MasterState applied")):
        if values.size:
            ax.hist(values, bins=60, histtype="step", label=label)
    ax.set(xlabel="ms", ylabel="messages", title="latency", yscale="log")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def clean_json(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: clean_json(v) for k, v in x.items()}
    return _finite(x)


def fmt(x: Any, spec: str = ".3g") -> str:
    return "-" if x is None else format(x, spec)


def latency_table(paths: dict[str, dict[str, Any]], spec: str) -> list[str]:
    """The lines of a markdown table of latency percentiles (`percentiles`' dicts by path)."""
    lines = ["| path | n | p50 ms | p99 ms | max ms |", "|---|---:|---:|---:|---:|"]
    for name, v in paths.items():
        lines.append(f"| {name.replace('_', ' ')} | {v['n']} | {fmt(v['p50_ms'], spec)} | "
                     f"{fmt(v['p99_ms'], spec)} | {fmt(v['max_ms'], spec)} |")
    return lines


def markdown(s: dict[str, Any]) -> str:
    """report.md of a summary (plot_mcap.plot_recording's)."""
    c, lat, force = s["chi"], s["latency"], s["force"]
    lines = [
        "# Run report", "",
        f"Recorded {fmt(s['duration_s'], '.1f')} s of the bus ({', '.join(s['recording'])}). "
        f"Figures: {', '.join(s['files'])}; numbers in summary.json.", "",
        "## Estimation", "", f"- truth: {s['truth']}.",
    ]
    if "chi_tot_first_per_m" in c:
        lines += [
            f"- {c['definition']} (UavState closest in stamp to each FeatureMap).",
            f"- chi_tot: {fmt(c['chi_tot_first_per_m'])} 1/m over {c['tracked_first']} features"
            f" -> {fmt(c['chi_tot_last_per_m'])} 1/m over {c['tracked_last']} "
            f"(drop {fmt(c['chi_tot_drop_ratio'], '.0%')}, {c['maps']} maps).",
            f"- mean chi error per feature: {fmt(c['chi_mean_first_per_m'])} -> "
            f"{fmt(c['chi_mean_last_per_m'])} 1/m; median map xy error at the end "
            f"{fmt(c['map_xy_error_median_last_m'])} m.",
        ]
    lines += [
        "", "## Force", "",
        f"- max |F_a| {fmt(force['fa_max_n'])} N, max |F_m| {fmt(force['fm_max_n'])} N, fresh "
        f"in {fmt(force['fresh_fraction'], '.0%')} of MasterStates.", "",
        "## Latency (bus clock, one host)", "",
        *latency_table(lat, ".2f"),
    ]
    lines += ["", "force -> master applied includes the 20 ms MasterState period (upper bound).",
              "", "## Rates and drops", "", "| table | messages | Hz | seq gaps |",
              "|---|---|---|---|"]
    for name, v in s["rates"].items():
        lines.append(f"| {name} | {v['messages']} | {fmt(v['rate_hz'], '.1f')} | "
                     f"{v['seq_gaps']} |")
    lines += ["", "Drops (last ServiceStatus of each service):", ""]
    for service, by_key in s["drops_by_service"].items():
        lines.append(f"- {service}: {sum(by_key.values())}"
                     + (f" ({', '.join(f'{k}: {n}' for k, n in by_key.items())})" if by_key
                        else ""))
    return "\n".join(lines) + "\n"
