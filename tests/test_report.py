"""The run's report (`make run`): drawn from the flight's recording by the pipeline of
`activeteleop plot`, on a synthetic recording and after a short real run of the stack sim."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from activeteleop import deploy
from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.recorder.recorder import McapRecorder
from activeteleop.services.uav_sim.service import UavSimSettings, features
from activeteleop.tools.launcher.stack import load_stack
from activeteleop.tools.launcher.supervisor import Supervisor
from activeteleop.tools.report import main_job

FILES = ("chi_error.png", "chi_tot.png", "force.png", "path.png", "latency.png", "summary.json",
         "report.md")


def _numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield x


def _synthetic_recording(out_dir: Path, truth: np.ndarray) -> None:
    """<out_dir>/recording.mcap, 10 s: UAV on a line at 200 Hz, a map at 2 Hz whose inverse
    depth error shrinks, forces at 15 Hz received 10 ms after the image, applied by MasterStates
    at 50 Hz, the true features, and one ServiceStatus with drops."""
    t0 = 1_700_000_000_000_000_000
    ms = 1_000_000
    h: dict[str, int] = {}
    events = []

    def header(name, stamp):
        seq = h.get(name, 0)
        h[name] = seq + 1
        return pb.Header(stamp_ns=stamp, seq=seq, source=name)

    def put(service, topic, msg, recv):
        events.append((recv, keys.key("uav1", service, topic), msg))

    def uav_at(t_ns):
        s = (t_ns - t0) * 1e-9
        return np.array([s, 0.5 * s, 32.0])

    put("uav-sim", "truth", messages.feature_truth(header("truth", t0), np.arange(len(truth)),
                                                   truth), t0)
    for k in range(2000):
        t = t0 + 5 * ms * k
        put("uav-sim", "state", messages.uav_state(header("uav_state", t), uav_at(t),
                                                   [1, 0.5, 0], 32.0, hovering=False), t + ms)
    ids = np.arange(len(truth))
    for k in range(20):
        t = t0 + 500 * ms * k
        p = uav_at(t)
        chi = 1.0 / np.linalg.norm(truth - p, axis=1) + 0.01 * math.exp(-k / 4)
        put("estimator", "map", messages.feature_map(
            header("map", t), ids, truth + 0.1, np.tile(np.eye(3), (len(ids), 1, 1)),
            np.ones(len(ids), bool), chi, np.full(len(ids), 1e-4), 0, 0), t + 2 * ms)
    forces = []
    for k in range(150):
        t = t0 + 66 * ms * k
        f = np.array([math.sin(k), math.cos(k)])
        forces.append((t, f))
        put("vision", "bearings", messages.bearings(header("bearings", t), [3, 7], np.array(
            [[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]]), image_seq=k), t + 4 * ms)
        put("estimator", "force", messages.assistive_force(header("force", t), f, [0.1, 0.2], 5),
            t + 10 * ms)
    for k in range(500):
        t = t0 + 20 * ms * k
        live = [(ts, f) for ts, f in forces if ts + 10 * ms <= t]
        f = live[-1][1] if live else np.zeros(2)
        f6 = np.concatenate([f, np.zeros(4)])
        # the master's own stamps: each force first applied at the tick 1 ms after its arrival
        stamps = {"force_stamp_ns": live[-1][0], "force_received_ns": live[-1][0] + 10 * ms,
                  "force_applied_ns": live[-1][0] + 11 * ms} if live else {}
        put("master", "state", messages.master_state(
            header("master_state", t), np.zeros(6), np.zeros(6), np.zeros(6), f6,
            feedback_enabled=True, force_fresh=bool(live), **stamps), t + ms)
    put("vision", "status", messages.service_status(header("status", t0),
                                                    {"activeteleop/v1/uav1/x/y": 3}), t0 + ms)
    rec = McapRecorder(out_dir / main_job.RECORDING)
    for n, (recv, key, msg) in enumerate(sorted(events, key=lambda e: e[0])):
        rec.write(key, codec.encode(msg), recv, sequence=n)
    rec.close()


def test_report_from_a_synthetic_recording(tmp_path):
    truth = features(UavSimSettings())
    _synthetic_recording(tmp_path, truth)
    summary = main_job.write_report(tmp_path)
    out = tmp_path / main_job.REPORT_DIR
    for name in FILES:
        assert (out / name).stat().st_size > 0, name
    assert summary == json.loads((out / "summary.json").read_text())
    assert summary["truth"] == "recorded (uav-sim/truth)"
    c = summary["chi"]
    assert c["maps"] == 20 and c["tracked_last"] == len(truth)
    # the error added to chi decays from 0.01 per feature
    assert c["chi_tot_first_per_m"] == pytest.approx(0.01 * len(truth) * np.mean(
        [math.exp(-k / 4) for k in range(3)]), rel=1e-3)
    assert c["chi_tot_drop_ratio"] > 0.9
    assert c["map_xy_error_median_last_m"] == pytest.approx(math.hypot(0.1, 0.1), rel=1e-6)
    lat = summary["latency"]
    assert lat["image_to_force_at_recorder"]["p50_ms"] == pytest.approx(10.0, abs=1e-3)
    assert lat["image_to_bearings_at_recorder"]["n"] == 150
    assert lat["image_to_bearings_at_recorder"]["p99_ms"] == pytest.approx(4.0, abs=1e-3)
    # forces arrive 10 ms after their image; MasterState at 50 Hz shows them within 20 ms
    applied = lat["force_to_master_applied"]
    assert applied["n"] > 140 and 0 <= applied["p50_ms"] <= 20.0 and applied["p99_ms"] <= 20.0
    e2e = lat["image_to_master_applied"]
    assert e2e["n"] == applied["n"] and 10.0 <= e2e["p50_ms"] <= 30.0
    exact = lat["image_to_applied_at_master"]
    assert exact["n"] == 150 and exact["p50_ms"] == exact["max_ms"] == pytest.approx(11.0)
    arrived = lat["image_to_force_at_master"]
    assert arrived["n"] == 150 and arrived["p99_ms"] == pytest.approx(10.0)
    assert summary["rates"]["uav_state"]["rate_hz"] == pytest.approx(200.0, rel=1e-3)
    assert summary["rates"]["map"]["messages"] == 20
    assert summary["rates"]["force"]["seq_gaps"] == 0
    assert summary["drops_by_service"] == {"vision": {"activeteleop/v1/uav1/x/y": 3}}
    assert all(math.isfinite(v) for v in _numbers(summary))
    text = (out / "report.md").read_text()
    assert "chi_tot: " in text and "| image to master applied | " in text
    assert (out / "record" / "map.csv").is_file()


def test_report_only_draws_again_from_the_recording_or_says_what_is_missing(tmp_path):
    _synthetic_recording(tmp_path, features(UavSimSettings()))
    cli = [sys.executable, "-m", "activeteleop", "report", "--only", "--out"]
    done = subprocess.run([*cli, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"report: {tmp_path / 'report' / 'report.md'}" in done.stdout
    assert "chi_tot " in done.stdout
    empty = tmp_path / "empty"
    empty.mkdir()
    done = subprocess.run([*cli, str(empty)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.startswith(f"activeteleop report: no recording at {empty}/recording.mcap")


def test_sim_stack_run_leaves_a_report(tmp_path):
    """The stack sim for 18 s on 127.0.0.1 (no collector: the recorder's file is the record),
    then the report."""
    stack = load_stack(deploy.stack_path("sim"))
    assert "report" not in stack.services and "recorder" in stack.services
    lines: list[str] = []
    sup = Supervisor(stack, out_dir=tmp_path, echo=lines.append)
    code = sup.run(18.0)
    assert code == 0, "\n".join(lines[-40:])
    assert all(not s.running() for s in sup._services.values())
    summary = main_job.write_report(tmp_path)
    for name in FILES:
        assert (tmp_path / "report" / name).stat().st_size > 0, name
    print(json.dumps({k: summary[k] for k in ("chi", "latency")}, indent=1))
    c = summary["chi"]
    assert summary["truth"] == "recorded (uav-sim/truth)"
    assert c["maps"] >= 10 and c["tracked_last"] > 0
    assert c["chi_tot_last_per_m"] < c["chi_tot_first_per_m"]
    for name in ("image_to_force_at_recorder", "force_to_master_applied",
                 "image_to_force_at_master", "image_to_applied_at_master"):
        v = summary["latency"][name]
        assert v["n"] > 50 and math.isfinite(v["p50_ms"]) and math.isfinite(v["p99_ms"])
    assert summary["rates"]["force"]["rate_hz"] > 5
    assert all(math.isfinite(v) for v in _numbers(summary))
