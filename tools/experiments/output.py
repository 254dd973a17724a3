"""Output helpers shared by the experiments: CSV, JSON, progress bar and figure saving."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Write equal-length columns to a CSV file with a header row."""
    names = list(columns)
    rows = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        writer.writerows(rows.tolist())


def write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def save_figure(fig: plt.Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class Progress:
    """A tqdm bar over the simulated runs of an experiment (silent when disabled)."""

    def __init__(self, total_runs: int, label: str, enabled: bool) -> None:
        self._bar = tqdm(
            total=total_runs, desc=label, unit="run", disable=not enabled, mininterval=0.5,
            bar_format="{l_bar}{bar}| {n:.2f}/{total} runs [{elapsed}<{remaining}]",
        )
        self._done = 0.0

    @contextmanager
    def run(self) -> Iterator:
        """Context for one simulated run; yields an on_progress(fraction) callback."""
        start = self._done

        def on_progress(fraction: float) -> None:
            self._bar.update(start + fraction - self._bar.n)

        yield on_progress
        self._done = start + 1.0
        self._bar.update(self._done - self._bar.n)

    def close(self) -> None:
        self._bar.close()


def plot_median_band(ax: plt.Axes, t: np.ndarray, runs: np.ndarray, color: str, label: str) -> None:
    """Median over seeds (rows of runs) with the interquartile range shaded."""
    ax.plot(t, np.median(runs, axis=0), color=color, label=f"{label} (median)")
    ax.fill_between(t, np.percentile(runs, 25, axis=0), np.percentile(runs, 75, axis=0),
                    color=color, alpha=0.2)


def run_seeds(
    name: str,
    seeds: int,
    runs_per_seed: int,
    out: Path,
    progress: bool,
    run_seed: Callable[[int, Progress], dict],
    finish: Callable[[list[dict]], dict],
    write_seed: Callable[[Path, int, dict], None] | None = None,
) -> dict:
    """Run every seed with a progress bar, write each seed's files (by default its columns to
    ``<name>_seed<n>.csv``), then the summary.json that `finish` returns (it also draws the
    plots)."""
    if write_seed is None:
        def write_seed(folder: Path, seed: int, columns: dict) -> None:
            write_csv(folder / f"{name}_seed{seed}.csv", columns)

    bar = Progress(seeds * runs_per_seed, name, progress)
    per_seed = []
    for seed in range(seeds):
        result = run_seed(seed, bar)
        write_seed(out, seed, result)
        per_seed.append(result)
    bar.close()
    summary = finish(per_seed)
    write_json(out / "summary.json", summary)
    return summary
