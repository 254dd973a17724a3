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


def test_first_passage_integral_window_and_paired_statistics():
    t = np.arange(5.0)
    assert metrics.first_passage_time(t, np.array([0.2, 0.01, 0.09, 0.02, 0.01]), 5.0) == 1.0
    assert metrics.first_passage_time(t, np.array([0.2] * 5), 5.0) == 5.0
    assert metrics.integral(t, np.ones(5), until=2.0) == 2.0
    assert metrics.integral(t, np.ones(5)) == 4.0
    # 9 wins of 10 pairs, one tie dropped: two-sided binomial p = 2 * 10/1024 ... over 9 + 1
    a = np.array([1.0] * 9 + [3.0, 2.0])
    b = np.array([2.0] * 9 + [2.0, 2.0])
    assert metrics.sign_test_p(a, b) == pytest.approx(2 * 11 / 1024)
    assert metrics.sign_test_p(b, b) == 1.0
    lo, hi = metrics.bootstrap_median_ratio_ci(np.full(8, 0.5), np.ones(8),
                                               np.random.default_rng(0), resamples=200)
    assert lo == hi == 0.5
    rng = np.random.default_rng(1)
    ratio_lo, ratio_hi = metrics.bootstrap_median_ratio_ci(
        rng.uniform(0.5, 1.0, 40), np.ones(40), rng, resamples=2000)
    assert 0.5 < ratio_lo < 0.75 < ratio_hi < 1.0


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
    for c in ("k_plus", "k_minus"):
        assert saved[c]["converged"] == 1
        assert saved[c]["median_first_passage_s"] <= saved[c]["median_convergence_s"]
    assert set(saved["paired"]) == {"convergence_s", "first_passage_s", "ise"}
    ise = saved["paired"]["ise"]
    assert (ise["wins"], ise["losses"], ise["sign_test_p"]) == (1, 0, 1.0)
    ratio = saved["k_plus"]["ise"][0] / saved["k_minus"]["ise"][0]
    assert ise["median_ratio"] == pytest.approx(ratio) and ise["ratio_ci95"] == [ratio, ratio]
    assert saved["ise_window_s"] == 10.0
    assert (tmp_path / "fig3_seed0.csv").stat().st_size > 0
    assert (tmp_path / "fig3_chi_error.png").stat().st_size > 0


def test_fig4_feedback_turns_the_flight_toward_exciting_directions(tmp_path):
    """The force (12) is orthogonal to v_s, so what it changes is the direction of flight: with
    feedback the flight excites the features more per unit speed, (3) / ||v||^2, in both seeds
    of both protocols here (6 s, acceptance 0.5). The summary holds every protocol and
    acceptance, the top-level keys are approach at 0.5, and the paired statistics agree with
    the per-seed values."""
    summary = fig4.run(seeds=2, out=tmp_path, progress=False, duration_s=6.0,
                       acceptances=(0.5,))
    assert set(summary["protocols"]) == {"approach", "wander"}
    assert summary["headline"] == {"protocol": "approach", "acceptance": 0.5}
    for protocol in ("approach", "wander"):
        entry = summary["protocols"][protocol]["acceptance"]["0.5"]
        on, off = entry["feedback_on"], entry["feedback_off"]
        for c in (on, off):
            assert c["median_ise_chi_tot"] > 0.0 and c["median_path_m"] > 1.0
            assert 0.0 < c["median_t10_s"] <= 6.0
            assert all(0.0 < q < 1.0 for q in c["direction_quality"])
        assert entry["direction_wins"] == 2
        assert on["median_direction_quality"] > off["median_direction_quality"] + 0.05
        assert entry["wins"] == sum(a < b for a, b in zip(on["ise_chi_tot"], off["ise_chi_tot"],
                                                          strict=True))
        lo, hi = entry["ratio_ci95"]
        ratios = np.array(on["ise_chi_tot"]) / np.array(off["ise_chi_tot"])
        assert ratios.min() <= lo <= entry["median_ise_ratio"] <= hi <= ratios.max()
        assert 0.0 < entry["sign_test_p"] <= 1.0 and entry["chi_tot_3s_ratio"] > 0.0
    headline = summary["protocols"]["approach"]["acceptance"]["0.5"]
    assert summary["feedback_on"] == headline["feedback_on"]
    assert summary["wins"] == headline["wins"] and summary["seeds"] == 2
    columns = (tmp_path / "fig4_seed0.csv").read_text().splitlines()
    header = columns[0].split(",")
    on_label, off_label = "approach_a0.5_feedback_on", "approach_a0.5_feedback_off"
    assert {"t", f"{on_label}_chi_tot", f"{off_label}_chi_tot", f"{on_label}_force_x",
            f"{on_label}_direction_quality", "wander_a0.5_feedback_on_chi_tot"} <= set(header)
    rows = np.array([[float(v) for v in line.split(",")] for line in columns[1:]])
    force = {label: np.abs(rows[:, [header.index(f"{label}_force_x"),
                                    header.index(f"{label}_force_y")]])
             for label in (on_label, off_label)}
    assert force[off_label].max() == 0.0 and force[on_label].max() > 0.05
    for png in ("fig4_chi_tot.png", "fig4_conditions.png", "fig5_force_seed0.png"):
        assert (tmp_path / png).stat().st_size > 0


def test_explore_maps_honestly_and_better_than_the_raw_gps_referenced_map(tmp_path):
    """One seed, 100 s of the tour. Neighbours (16) re-initialise better than the GPS-only
    baseline; the map placed with the navigation filter's positions is closer to the truth than
    the one referenced by each raw GPS fix, and its covariance is honest (NEES about 1) where
    the information fusion of raw-GPS images is overconfident. Measured: RMSE 0.44 against
    0.69 m, NEES 0.80 against 3.8. (With the navigation filter, a GPS re-initialisation is about
    as good as one from neighbours, so those two are only reported.)"""
    summary = explore.run(seeds=1, out=tmp_path, progress=False, duration_s=100.0)
    for key in ("reinit_neighbours", "reinit_gps", "reentry_error_neighbours",
                "reentry_error_gps", "map_rmse_m", "map_nees", "gps_only_rmse_m",
                "gps_only_nees", "reinit_gps_only_baseline_map_rmse_m"):
        assert key in summary
    assert summary["reinit_neighbours"] > 0
    assert summary["reinit_gps_only_baseline"] > 0
    assert summary["reentry_error_neighbours"] < summary["reentry_error_gps_only_baseline"]
    # one GPS fix is sqrt(3 x 7.5) = 4.7 m RMS: both maps must average far below that
    assert 0.0 < summary["map_rmse_m"] < 0.8 * summary["gps_only_rmse_m"] < 1.0
    assert 0.5 < summary["map_nees"] < 2.0 < summary["gps_only_nees"]
    assert summary["mapped_features"][0] > 50
    assert (tmp_path / "explore_map_seed0.png").exists()


def test_cli_runs_an_experiment_and_rejects_bad_arguments(tmp_path):
    """Through the command line (the shortest experiment, hover: fig3's own run is tested in
    process above)."""
    cmd = [sys.executable, "-m", "activeteleop", "experiment", "hover", "--seeds", "1",
           "--out", str(tmp_path), "--quiet"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"hover: summary and plots in {tmp_path}" in done.stdout
    assert "navigation" in done.stdout and "measured" in done.stdout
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
    stays within 10 points of its start and the converged one within 5 %, with its chi NEES in
    the 95 % band; the paper's averaged measured velocity pulls the unconverged one down by more
    than 30 points (defect 1; measured -93, against -2 with the filter)."""
    summary = hover.run(seeds=6, out=tmp_path, progress=False, duration_s=8.0)
    nav, measured = summary["navigation"], summary["measured"]
    assert abs(nav["unconverged_drift_pct_median"]) < 10.0
    assert nav["converged_abs_err_pct_p95"] < 5.0
    assert measured["unconverged_drift_pct_median"] < -30.0
    assert summary["unconverged_drift_pct_median"] == nav["unconverged_drift_pct_median"]
    lo, hi = summary["converged_nees_band95"]
    assert 0.0 < lo < 1.0 < hi
    assert lo < nav["converged_nees_mean"] < hi       # measured 0.66 in [0.21, 2.41]
    assert (tmp_path / "hover_chi_error.png").stat().st_size > 0
    header = (tmp_path / "hover_seed0.csv").read_text().splitlines()[0].split(",")
    assert {"t", "unconverged_err_pct_navigation", "converged_nees_measured"} <= set(header)
