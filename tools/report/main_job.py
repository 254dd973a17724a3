"""`make run` (`activeteleop report`): the shipped stack ``sim`` for a bounded time, then the
report of its recording, drawn by the same pipeline as `activeteleop plot` (tools.plot_mcap).

``<out>/recording.mcap`` is the flight (the stack's recorder), ``<out>/report/`` its report:
chi_error.png, chi_tot.png, force.png, path.png, latency.png, summary.json, report.md and the
tables under record/. `report --only` draws the report again from the recording.
"""

from __future__ import annotations

from pathlib import Path

from activeteleop.tools.report import plot as plot_mcap
from activeteleop.tools.report.figures import fmt

REPORT_DIR = "report"
RECORDING = "recording.mcap"


def write_report(out_dir: Path) -> dict:
    """The report of ``<out_dir>/recording.mcap`` into ``<out_dir>/report/`` (FileNotFoundError
    without a recording); returns its summary."""
    return plot_mcap.plot_recording(Path(out_dir) / RECORDING, Path(out_dir) / REPORT_DIR)


def print_summary(out_dir: Path, summary: dict) -> None:
    c, lat = summary["chi"], summary["latency"]["image_to_force_at_recorder"]
    if "chi_tot_first_per_m" in c:
        print(f"chi_tot {fmt(c['chi_tot_first_per_m'])} -> {fmt(c['chi_tot_last_per_m'])} 1/m; "
              f"image->force p50/p99 {fmt(lat['p50_ms'], '.1f')}/{fmt(lat['p99_ms'], '.1f')} ms")
    print(f"report: {Path(out_dir) / REPORT_DIR / 'report.md'} (plots and summary.json beside "
          "it)")


def run_main_job(out_dir: Path, duration_s: float) -> int:
    """Run the shipped stack sim for duration_s into out_dir, then write and print its report."""
    from activeteleop import deploy
    from activeteleop.tools.launcher import up

    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    code = up(deploy.stack_path("sim"), duration_s, out_dir)
    try:
        summary = write_report(out_dir)
    except FileNotFoundError:
        print(f"activeteleop: no recording in {out_dir} (launcher exit {code})")
        return code or 1
    print_summary(out_dir, summary)
    return code
