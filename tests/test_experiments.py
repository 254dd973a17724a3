"""The experiments end to end on short runs: files, summary keys and the paper's direction."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from activeteleop.tools.experiments import explore, fig3, fig4, hover, metrics


def test_convergence_time_semantics():
    t = np.arange(5.0)

    def conv(errors):
        return metrics.convergence_time(t, np.array(errors), duration=5.0)

    assert conv([0.2, 0.1, 0.01, 0.02, 0.01]) == 2.0
    assert conv([0.2, 0.01, 0.09, 0.02, 0.01]) == 3.0
    assert conv([0.2, 0.01, 0.01, 0.02, 0.3]) == 5.0  # never converged: the full duration
    assert conv([0.2, 0.3, 0.3, 0.3, 0.01]) == 4.0  # converged at the last image
    assert conv([0.01] * 5) == 0.0
    assert conv([0.2, np.nan, 0.01, 0.01, 0.01]) == 2.0


def test_chi_tot_and_rmse():
    chi = np.array([[0.03, 0.05], [0.03, 0.05]])
    hat = np.array([[0.04, np.nan], [0.03, 0.06]])
    np.testing.assert_allclose(metrics.chi_tot(hat, chi), [1e-4, 1e-4])
    assert metrics.rmse(np.array([[3.0, 4.0, 0.0]]), np.zeros((1, 3))) == 5.0


def test_fig3_k_plus_beats_k_minus_and_writes_its_outputs(tmp_path):
    summary = fig3.run(seeds=1, out=tmp_path, progress=False, duration_s=15.0)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved == json.loads(json.dumps(summary))
    for c in ("k_plus", "k_minus", "autopilot"):
        assert saved[c]["median_ise"] > 0.0
    # k = +1 and the autonomous law (4) converge within the run; k = -1 is slower (Fig. 3)
    assert saved["k_plus"]["median_convergence_s"] < 15.0
    assert saved["autopilot"]["median_convergence_s"] < 15.0
    assert saved["k_plus"]["median_convergence_s"] < saved["k_minus"]["median_convergence_s"]
    assert saved["seeds"] == 1 and saved["wins"] == 1
    assert saved["k_plus"]["median_ise"] < saved["k_minus"]["median_ise"]
    assert (tmp_path / "fig3_seed0.csv").stat().st_size > 0
    assert (tmp_path / "fig3_chi_error.png").stat().st_size > 0


def test_fig4_feedback_turns_the_flight_toward_exciting_directions(tmp_path):
    """The force (12) is orthogonal to v_s, so what it changes is the direction of flight: with
    feedback the flight excites the features more per unit speed, (3) / ||v||^2, in every seed
    (12 of 12 at 6 s here). Whether that lowers the integral of chi_tot within 6 s is not
    asserted: the ramp from hover dominates it (docs/experiments.md)."""
    summary = fig4.run(seeds=2, out=tmp_path, progress=False, duration_s=6.0)
    on, off = summary["feedback_on"], summary["feedback_off"]
    for c in (on, off):
        assert c["median_ise_chi_tot"] > 0.0
        assert all(0.0 < q < 1.0 for q in c["direction_quality"])
    assert summary["direction_wins"] == 2
    assert on["median_direction_quality"] > off["median_direction_quality"] + 0.05
    assert summary["wins"] == sum(a < b for a, b in zip(on["ise_chi_tot"], off["ise_chi_tot"],
                                                        strict=True))
    columns = (tmp_path / "fig4_seed0.csv").read_text().splitlines()
    header = columns[0].split(",")
    assert {"t", "chi_tot_feedback_on", "chi_tot_feedback_off", "force_x_feedback_on",
            "direction_quality_feedback_on"} <= set(header)
    rows = np.array([[float(v) for v in line.split(",")] for line in columns[1:]])
    force = {c: np.abs(rows[:, [header.index(f"force_x_{c}"), header.index(f"force_y_{c}")]])
             for c in ("feedback_on", "feedback_off")}
    assert force["feedback_off"].max() == 0.0 and force["feedback_on"].max() > 0.05
    assert (tmp_path / "fig4_chi_tot.png").exists() and (tmp_path / "fig5_force_seed0.png").exists()


def test_explore_reinitialises_from_neighbours_better_than_from_gps(tmp_path):
    summary = explore.run(seeds=1, out=tmp_path, progress=False, duration_s=100.0)
    for key in ("reinit_neighbours", "reinit_gps", "reentry_error_neighbours",
                "reentry_error_gps", "map_rmse_m", "gps_only_rmse_m"):
        assert key in summary
    assert summary["reinit_neighbours"] > 0
    assert summary["reinit_gps_only_baseline"] > 0
    assert summary["reentry_error_neighbours"] < summary["reentry_error_gps_only_baseline"]
    # one GPS fix is sqrt(3 x 7.5) = 4.7 m RMS; fusing the images of a feature must average
    # that down (0.65 m for this seed at 100 s; 0.38 m over 5 seeds of the full tour)
    assert 0.0 < summary["map_rmse_m"] < 1.0 and 0.0 < summary["gps_only_rmse_m"] < 1.0
    assert summary["reentry_error_neighbours"] < summary["reentry_error_gps"]
    assert summary["mapped_features"][0] > 50
    assert (tmp_path / "explore_map_seed0.png").exists()


def test_cli_runs_an_experiment_and_rejects_bad_arguments(tmp_path):
    cmd = [sys.executable, "-m", "activeteleop", "experiment", "fig3", "--seeds", "1",
           "--out", str(tmp_path), "--quiet"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "k_plus" in done.stdout
    assert json.loads((tmp_path / "summary.json").read_text())["seeds"] == 1
    bad = subprocess.run(cmd[:-4] + ["--seeds", "0", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0
    assert "seeds" in bad.stderr


@pytest.mark.parametrize("name", ["nope"])
def test_cli_unknown_experiment_is_refused(name):
    done = subprocess.run([sys.executable, "-m", "activeteleop", "experiment", name],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "invalid choice" in done.stderr


def test_cli_acceptance_is_refused_for_fig3_and_checked_for_range(tmp_path):
    base = [sys.executable, "-m", "activeteleop", "experiment"]
    done = subprocess.run(base + ["fig3", "--acceptance", "0.3", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "fig3 has no operator" in done.stderr
    done = subprocess.run(base + ["fig4", "--acceptance", "2", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "[0, 1]" in done.stderr


def test_delay_writes_the_energy_balance_per_delay(tmp_path):
    from activeteleop.tools.experiments import delay

    summary = delay.run(seeds=1, out=tmp_path, progress=False, duration_s=4.0,
                        delays_ms=(0, 300))
    assert summary["delays_ms"] == [0, 300]
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for d in ("0", "300"):
        for c in ("tank", "no_tank"):
            entry = on_disk[d][c]
            assert set(entry) >= {"energy_violation_j", "median_ise_chi_tot"}
            assert entry["energy_violation_j"] >= 0.0 and entry["median_ise_chi_tot"] > 0.0
        assert on_disk[d]["tank"]["energy_violation_j"] == 0.0
    assert on_disk["300"]["no_tank"]["energy_violation_j"] > on_disk["300"]["tank"][
        "energy_violation_j"]
    assert (tmp_path / "delay_summary.png").exists()
    assert (tmp_path / "delay_energy_seed0.png").exists()
    header = (tmp_path / "delay_seed0.csv").read_text().splitlines()[0].split(",")
    assert {"t", "chi_tot_tank_300ms", "energy_no_tank_300ms", "tank_tank_0ms"} <= set(header)


def test_cli_delays_are_checked(tmp_path):
    base = [sys.executable, "-m", "activeteleop", "experiment"]
    done = subprocess.run(base + ["delay", "--delays", "0,-5", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "delays" in done.stderr
    done = subprocess.run(base + ["fig4", "--delays", "0,50", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0 and "for the delay experiment" in done.stderr


def test_hover_holds_the_inverse_depth_with_the_navigation_filter_not_with_the_measured_velocity(
        tmp_path):
    """Reduced hover (6 seeds, 8 s): with the navigation filter the unconverged feature's chi
    stays within 10 points of its start and the converged one within 5 %; the paper's averaged
    measured velocity pulls the unconverged one down by more than 30 points (defect 1)."""
    summary = hover.run(seeds=6, out=tmp_path, progress=False, duration_s=8.0)
    nav, measured = summary["navigation"], summary["measured"]
    assert abs(nav["unconverged_drift_pct_median"]) < 10.0
    assert nav["converged_abs_err_pct_p95"] < 5.0
    assert measured["unconverged_drift_pct_median"] < -30.0
    assert summary["unconverged_drift_pct_median"] == nav["unconverged_drift_pct_median"]
    lo, hi = summary["converged_nees_band95"]
    assert 0.0 < lo < 1.0 < hi
    assert (tmp_path / "hover_chi_error.png").stat().st_size > 0
    header = (tmp_path / "hover_seed0.csv").read_text().splitlines()[0].split(",")
    assert {"t", "unconverged_err_pct_navigation", "converged_nees_measured"} <= set(header)
