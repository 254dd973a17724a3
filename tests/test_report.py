"""The run's report: the writer on synthetic records, and a short real run of deploy/sim.toml."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.report.service import RECORD_DIR, TABLES, Recorder
from activeteleop.services.uav_sim.service import UavSimSettings, features
from activeteleop.tools import report
from activeteleop.tools.launcher.stack import load_stack
from activeteleop.tools.launcher.supervisor import Supervisor

ROOT = Path(__file__).resolve().parents[1]
FILES = ("chi_error.png", "chi_tot.png", "force.png", "path.png", "latency.png", "summary.json",
         "report.md")


def _numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield x


def _synthetic_record(folder: Path, truth: np.ndarray) -> None:
    """10 s: UAV on a line at 200 Hz, a map at 2 Hz whose inverse depth error shrinks, forces
    at 15 Hz received 10 ms after the image, applied by MasterStates at 50 Hz."""
    rec = Recorder()
    t0 = 1_700_000_000_000_000_000
    ms = 1_000_000
    h = {}

    def header(name, stamp):
        seq = h.get(name, 0)
        h[name] = seq + 1
        return pb.Header(stamp_ns=stamp, seq=seq, source=name)

    def put(table, msg, recv):
        base = [recv, msg.header.stamp_ns, msg.header.seq, msg.header.source]
        rec.rows[table].extend(base + extra for extra in TABLES[table][3](msg))

    def uav_at(t_ns):
        s = (t_ns - t0) * 1e-9
        return np.array([s, 0.5 * s, 32.0])

    for k in range(2000):
        t = t0 + 5 * ms * k
        put("uav_state", messages.uav_state(header("uav_state", t), uav_at(t), [1, 0.5, 0],
                                            32.0, hovering=False), t + ms)
    ids = np.arange(len(truth))
    for k in range(20):
        t = t0 + 500 * ms * k
        p = uav_at(t)
        chi = 1.0 / np.linalg.norm(truth - p, axis=1) + 0.01 * math.exp(-k / 4)
        put("map", messages.feature_map(header("map", t), ids, truth + 0.1, np.tile(np.eye(3),
                                        (len(ids), 1, 1)), np.ones(len(ids), bool), chi,
                                        np.full(len(ids), 1e-4), 0, 0), t + 2 * ms)
    forces = []
    for k in range(150):
        t = t0 + 66 * ms * k
        f = np.array([math.sin(k), math.cos(k)])
        forces.append((t, f))
        put("force", messages.assistive_force(header("force", t), f, [0.1, 0.2], 5),
            t + 10 * ms)
    for k in range(500):
        t = t0 + 20 * ms * k
        live = [f for ts, f in forces if ts + 10 * ms <= t]
        f = live[-1] if live else np.zeros(2)
        f6 = np.concatenate([f, np.zeros(4)])
        put("master_state", messages.master_state(header("master_state", t), np.zeros(6),
                                                  np.zeros(6), np.zeros(6), f6,
                                                  feedback_enabled=True,
                                                  force_fresh=bool(live)), t + ms)
    status = rec.status_handler("vision")
    status(messages.service_status(header("status", t0), {"activeteleop/v1/uav1/x/y": 3}))
    rec.write(folder / RECORD_DIR)


def test_report_from_synthetic_record(tmp_path):
    truth = features(UavSimSettings())
    _synthetic_record(tmp_path, truth)
    summary = report.write_report(tmp_path, truth)
    for name in FILES:
        assert (tmp_path / "report" / name).stat().st_size > 0, name
    assert summary == json.loads((tmp_path / "report" / "summary.json").read_text())
    c = summary["chi"]
    assert c["maps"] == 20 and c["tracked_last"] == len(truth)
    # the error added to chi decays from 0.01 per feature
    assert c["chi_tot_first_per_m"] == pytest.approx(0.01 * len(truth) * np.mean(
        [math.exp(-k / 4) for k in range(3)]), rel=1e-3)
    assert c["chi_tot_drop_ratio"] > 0.9
    lat = summary["latency"]
    assert lat["image_to_force_at_collector"]["p50_ms"] == pytest.approx(10.0, abs=1e-3)
    # forces arrive 10 ms after their image; MasterState at 50 Hz shows them within 20 ms
    applied = lat["force_to_master_applied"]
    assert applied["n"] > 140 and 0 <= applied["p50_ms"] <= 20.0 and applied["p99_ms"] <= 20.0
    assert summary["rates"]["uav_state"]["rate_hz"] == pytest.approx(200.0, rel=1e-3)
    assert summary["rates"]["map"]["messages"] == 20
    assert summary["rates"]["force"]["seq_gaps"] == 0
    assert summary["drops_by_service"] == {"vision": {"activeteleop/v1/uav1/x/y": 3}}
    assert all(math.isfinite(v) for v in _numbers(summary))
    assert "chi_tot" in (tmp_path / "report" / "report.md").read_text()


def test_report_on_an_empty_record_does_not_fail(tmp_path):
    Recorder().write(tmp_path / RECORD_DIR)
    summary = report.write_report(tmp_path, features(UavSimSettings()))
    assert summary["chi"]["maps"] == 0
    assert summary["latency"]["image_to_force_at_collector"]["n"] == 0


def test_sim_stack_run_leaves_a_report(tmp_path):
    """deploy/sim.toml (with the report collector) for 18 s on 127.0.0.1, then the report."""
    stack = load_stack(ROOT / "deploy" / "sim.toml")
    assert "report" in stack.services
    lines: list[str] = []
    sup = Supervisor(stack, out_dir=tmp_path, echo=lines.append)
    code = sup.run(18.0)
    assert code == 0, "\n".join(lines[-40:])
    assert all(not s.running() for s in sup._services.values())
    record = tmp_path / RECORD_DIR
    for name in ("uav_state", "force", "master_state", "map", "image", "status"):
        assert (record / f"{name}.csv").is_file(), name
    summary = report.write_report(tmp_path, features(UavSimSettings()))
    for name in FILES:
        assert (tmp_path / "report" / name).stat().st_size > 0, name
    print(json.dumps({k: summary[k] for k in ("chi", "latency")}, indent=1))
    c = summary["chi"]
    assert c["maps"] >= 10 and c["tracked_last"] > 0
    assert c["chi_tot_last_per_m"] < c["chi_tot_first_per_m"]
    for name in ("image_to_force_at_collector", "force_to_master_applied"):
        v = summary["latency"][name]
        assert v["n"] > 50 and math.isfinite(v["p50_ms"]) and math.isfinite(v["p99_ms"])
    assert summary["rates"]["force"]["rate_hz"] > 5
    assert all(math.isfinite(v) for v in _numbers(summary))
