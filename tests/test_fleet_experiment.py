"""The fleet experiment (tools/experiments/fleet.py): its tours, its outputs and its CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from activeteleop.tools.experiments import fleet


@pytest.mark.parametrize("vehicles", [1, 2, 3, 4, 6])
def test_every_single_uav_lane_is_flown_by_some_vehicle(vehicles: int) -> None:
    offsets = np.arange(vehicles) * fleet.SPACING_M - 0.5 * fleet.SPACING_M * (vehicles - 1)
    flown = {round(c + o, 6) for c in fleet.centre_lanes(vehicles) for o in offsets}
    assert set(fleet.LANES_Y) <= flown
    assert len(fleet.centre_lanes(vehicles)) == -(-len(fleet.LANES_Y) // vehicles)
    waypoints = fleet.tour(vehicles)
    assert waypoints.shape == (2 * len(fleet.centre_lanes(vehicles)), 2)
    assert set(np.abs(waypoints[:, 0])) == {65.0}


def test_a_short_fleet_run_writes_its_summary_csv_and_plots(tmp_path) -> None:
    summary = fleet.run(seeds=1, out=tmp_path, progress=False, sizes=(2, 1), duration_s=8.0,
                        warmup_s=2.0)
    assert summary["sizes"] == [1, 2] and summary["warmup_s"] == 2.0
    for n in ("1", "2"):
        entry = summary["fleet"][n]
        for key in ("median_time_to_90pct_s", "median_map_rmse_m", "median_map_nees",
                    "median_vehicle_map_rmse_m", "reached_90pct", "speedup_vs_1"):
            assert key in entry
        assert np.isfinite(entry["median_map_rmse_m"]) and entry["median_map_nees"] > 0
    # the UAVs depart from their commands (the tracking error); the layer holds the slots
    assert 0 < summary["fleet"]["2"]["max_formation_error_m"] < 0.5
    # two vehicles 24 m apart see common features, and the merge fuses them
    assert summary["fleet"]["2"]["median_shared_features"] > 0
    # 10 s of a 900 m tour: far from 90 %
    assert summary["fleet"]["1"]["reached_90pct"] == 0
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["fleet"]["2"]["median_shared_features"] == \
        summary["fleet"]["2"]["median_shared_features"]
    lines = (tmp_path / "fleet_seed0_2uav.csv").read_text().splitlines()
    assert lines[0] == "t,coverage,map_rmse_m"
    assert float(lines[1].split(",")[0]) == -2.0      # times count from the tour's start
    assert (tmp_path / "fleet_coverage.png").stat().st_size > 10_000
    assert (tmp_path / "fleet_paths_seed0.png").stat().st_size > 10_000


def test_the_operator_holds_during_the_warm_up() -> None:
    from activeteleop.services.operator.arm import WaypointIntention

    hold = fleet.HoldThen(WaypointIntention(np.array([[100.0, 0.0]]), speed=3.0), 5.0)
    assert np.all(hold.velocity(4.9, np.zeros(2)) == 0)
    np.testing.assert_allclose(hold.velocity(5.0, np.zeros(2)), [3.0, 0.0])


@pytest.mark.parametrize(("args", "message"), [
    (["fleet", "--uavs", "0,2"], "fleet sizes must be >= 1"),
    (["fleet", "--uavs", "two"], "comma-separated fleet sizes"),
    (["fig4", "--uavs", "1,2"], "--uavs is for the fleet experiment"),
    (["fleet", "--warmup", "-1"], "must be >= 0 s"),
    (["explore", "--warmup", "5"], "--warmup is for the fleet experiment"),
])
def test_cli_fleet_sizes_are_checked(tmp_path, args: list[str], message: str) -> None:
    done = subprocess.run([sys.executable, "-m", "activeteleop", "experiment", *args,
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 if "is for the" not in message else done.returncode != 0
    assert message in done.stderr
    assert "Traceback" not in done.stderr
