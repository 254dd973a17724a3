"""`activeteleop plot`: plots and summary.json from a synthetic MCAP recording."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from activeteleop.protocol import codec, keys, messages
from activeteleop.services.recorder.recorder import McapRecorder
from activeteleop.services.uav_sim.service import UavSimSettings, features
from activeteleop.tools.report import plot as plot_mcap

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
PLOTS = ("chi_error.png", "chi_tot.png", "force.png", "path.png", "latency.png", "report.md")


def _numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _numbers(v)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield x


def _uav_at(t_ns: int) -> np.ndarray:
    s = (t_ns - T0) * 1e-9
    return np.array([-5.0 + s, 0.5 * s, 32.0])


def _write_recording(path: Path, chunk_size: int = 1024 * 1024, with_truth: bool = True) -> None:
    """8 s: UavState at 50 Hz, a FeatureMap of the sim's default features at 2 Hz whose
    inverse depth (and position) errors shrink geometrically, AssistiveForce at 15 Hz,
    MasterState at 50 Hz applying it and (with_truth) the true features at 1 Hz."""
    truth = features(UavSimSettings())
    rng = np.random.default_rng(3)
    stampers = {name: codec.HeaderStamper(name)
                for name in ("uav", "est", "force", "master", "truth")}
    rec = McapRecorder(path, chunk_size=chunk_size)
    k_uav = keys.key("uav1", "uav-sim", "state")
    k_map = keys.key("uav1", "estimator", "map")
    k_force = keys.key("uav1", "estimator", "force")
    k_master = keys.key("uav1", "master", "state")
    events = []
    for k in range(8 if with_truth else 0):
        t = T0 + 1000 * MS * k
        msg = messages.feature_truth(stampers["truth"].header(t), np.arange(len(truth)), truth)
        events.append((t + MS, keys.key("uav1", "uav-sim", "truth"), msg))
    for k in range(400):
        t = T0 + 20 * MS * k
        msg = messages.uav_state(stampers["uav"].header(t), _uav_at(t), [1.0, 0.5, 0.0], 32.0,
                                 hovering=False)
        events.append((t + MS, k_uav, msg))
    n = len(truth)
    ids = np.arange(n)
    offsets = rng.normal(size=(n, 3))
    signs = rng.choice([-1.0, 1.0], size=n)
    for k in range(16):
        t = T0 + 500 * MS * k + 7 * MS
        scale = 0.6 ** k
        chi_true = 1.0 / np.linalg.norm(truth - _uav_at(t), axis=1)
        chi = chi_true * (1.0 + 0.5 * scale * signs)
        msg = messages.feature_map(stampers["est"].header(t), ids, truth + 2.0 * scale * offsets,
                                   np.tile(np.eye(3), (n, 1, 1)), np.ones(n, dtype=bool), chi,
                                   np.full(n, 1e-4), 0, 0)
        events.append((t + 2 * MS, k_map, msg))
    for k in range(120):
        t = T0 + round(k * 1e9 / 15)
        fa = np.array([math.sin(0.3 * k), math.cos(0.3 * k)])
        msg = messages.assistive_force(stampers["force"].header(t), fa, 0.5 * fa, 5)
        events.append((t + 10 * MS, k_force, msg))
    for k in range(400):
        t = T0 + 20 * MS * k + 5 * MS
        fa = np.array([math.sin(0.3 * (k // 3.34)), 0.0])
        f_m = [fa[0], fa[1], 0, 0, 0, 0]
        msg = messages.master_state(stampers["master"].header(t), np.zeros(6), np.zeros(6),
                                    np.zeros(6), f_m, feedback_enabled=True, force_fresh=True)
        events.append((t, k_master, msg))
    events.sort(key=lambda e: e[0])
    for i, (recv, key, msg) in enumerate(events):
        rec.write(key, codec.encode(msg), recv, sequence=i)
    rec.close()


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    _write_recording(path)
    return path


def test_plot_recording_converges(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "plots"
    summary = plot_mcap.plot_recording(recording, out)
    for name in PLOTS:
        assert (out / name).stat().st_size > 1000, name
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == summary
    assert all(math.isfinite(v) for v in _numbers(on_disk))
    assert summary["read"]["complete"] and summary["read"]["messages"] == 944
    assert summary["truth"] == "recorded (uav-sim/truth)"
    c = summary["chi"]
    assert c["maps"] == 16 and c["features"] == UavSimSettings().n_features
    assert c["chi_tot_last_per_m"] < 0.01 * c["chi_tot_first_per_m"]
    assert c["chi_tot_drop_ratio"] > 0.99
    assert summary["force"]["fa_max_n"] == pytest.approx(1.0, abs=1e-6)
    assert summary["rates"]["uav_state"]["messages"] == 400
    assert summary["rates"]["map"]["messages"] == 16
    assert summary["latency"]["image_to_force_at_recorder"]["p50_ms"] == pytest.approx(10.0)
    assert (out / "record" / "map.csv").is_file()


def test_recording_without_truth_plots_no_chi_error_unless_a_world_is_assumed(tmp_path):
    path = tmp_path / "no_truth.mcap"
    _write_recording(path, with_truth=False)
    summary = plot_mcap.plot_recording(path, tmp_path / "recorded")
    assert summary["truth"].startswith("none: the recording has no uav-sim/truth")
    assert summary["files"] == ["force.png", "path.png", "latency.png"]
    assumed = plot_mcap.plot_recording(path, tmp_path / "assumed", truth="sim-default")
    assert "default world" in assumed["truth"]
    assert assumed["chi"]["chi_tot_drop_ratio"] > 0.99


def test_recorded_truth_is_indexed_by_feature_id(tmp_path):
    path = tmp_path / "sparse.mcap"
    with McapRecorder(path) as rec:
        msg = messages.feature_truth(codec.HeaderStamper("sim").header(T0), [2, 5],
                                     [[1.0, 2.0, 0.0], [3.0, 4.0, 0.5]])
        rec.write(keys.key("uav1", "uav-sim", "truth"), codec.encode(msg), T0)
    _, _, _, recorded = plot_mcap.recording_tables(path, tmp_path / "record")
    true = plot_mcap.truth_by_id(recorded)
    assert true.shape == (6, 3)
    assert true[5].tolist() == [3.0, 4.0, 0.5] and true[2].tolist() == [1.0, 2.0, 0.0]
    assert np.isnan(true[[0, 1, 3, 4]]).all()
    assert plot_mcap.truth_by_id(None) is None


def test_plot_without_truth(recording: Path, tmp_path: Path) -> None:
    summary = plot_mcap.plot_recording(recording, tmp_path, truth="none")
    assert not (tmp_path / "chi_error.png").exists()
    assert (tmp_path / "path.png").is_file() and (tmp_path / "force.png").is_file()
    assert summary["truth"] == "none"
    assert summary["files"] == ["force.png", "path.png", "latency.png"]
    assert summary["map_features_last"] == UavSimSettings().n_features


def test_plot_truncated_recording(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _write_recording(path, chunk_size=4096)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    summary = plot_mcap.plot_recording(cut, tmp_path / "out")
    assert not summary["read"]["complete"]
    assert 0 < summary["read"]["messages"] < 944
    assert "truncated" in summary["read"]["summary"]
    assert (tmp_path / "out" / "path.png").is_file()
    assert all(math.isfinite(v) for v in _numbers(summary))


def test_cli_plot(recording: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli"
    done = subprocess.run(
        [sys.executable, "-c", "from activeteleop.cli import main; main()", "plot",
         str(recording), "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    assert "944 messages" in done.stdout and "summary.json" in done.stdout
    for name in PLOTS:
        assert (out / name).is_file()


def test_status_messages_become_drops(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    rec = McapRecorder(path)
    h = codec.HeaderStamper("vision").header(T0)
    rec.write(keys.key("uav1", "vision", "status"),
              codec.encode(messages.service_status(h, {"k": 3})), T0)
    rec.write(keys.key("uav1", "estimator", "map"), b"\xff\xff garbage", T0 + 1)
    rec.close()
    summary = plot_mcap.plot_recording(path, tmp_path / "o", truth="none")
    assert summary["drops_by_service"] == {"vision": {"k": 3}}
    assert sum(summary["undecodable_by_key"].values()) == 1
