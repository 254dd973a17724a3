"""`activeteleop info FILE.mcap` (tools/recording/info.py): a recording's channels, counts, rates,
duration, profile and metadata; a truncated one read to its last chunk; another file refused."""

from __future__ import annotations

import json
import subprocess
import sys

from support import bus_messages

from activeteleop.services.recorder.recorder import McapRecorder
from activeteleop.tools.recording import info as mcap_info


def _record(path, msgs, **kwargs):
    rec = McapRecorder(path, chunk_size=2048,
                       metadata={"activeteleop": {"stack": "sim", "vehicle": "uav1"}}, **kwargs)
    for i, (key, payload) in enumerate(msgs):
        rec.write(key, payload, log_time_ns=1_000_000_000 + i * 10_000_000)   # 100 Hz
    rec.close()
    return rec


def test_a_finished_recording_is_read_from_its_summary(tmp_path):
    msgs = bus_messages(300)
    path = tmp_path / "run.mcap"
    _record(path, msgs)
    out = mcap_info.info(path)
    assert out["complete"] and out["profile"] == "activeteleop"
    assert out["messages"] == 300 and out["duration_s"] == 2.99
    assert out["metadata"] == {"activeteleop": {"stack": "sim", "vehicle": "uav1"}}
    counts: dict[str, int] = {}
    for key, _ in msgs:
        counts[key] = counts.get(key, 0) + 1
    assert {c["topic"]: c["messages"] for c in out["channels"]} == counts
    assert [c["topic"] for c in out["channels"]] == sorted(counts)
    for c in out["channels"]:
        assert c["rate_hz"] == round(c["messages"] / 2.99, 2)
    table = mcap_info.text(out)
    assert "300 messages on" in table and "metadata activeteleop: stack=sim, vehicle=uav1" in table


def test_a_truncated_recording_is_read_to_its_last_chunk_and_says_so(tmp_path):
    path = tmp_path / "run.mcap"
    _record(path, bus_messages(300))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 3])
    out = mcap_info.info(cut)
    assert not out["complete"] and 0 < out["messages"] < 300
    assert "truncated" in mcap_info.text(out)


def test_the_command_prints_json_and_refuses_another_file(tmp_path):
    path = tmp_path / "run.mcap"
    _record(path, bus_messages(50))
    done = subprocess.run([sys.executable, "-m", "activeteleop", "info", str(path), "--json"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and json.loads(done.stdout)["messages"] == 50
    other = tmp_path / "notes.txt"
    other.write_text("not a recording\n")
    done = subprocess.run([sys.executable, "-m", "activeteleop", "info", str(other)],
                          capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stderr) == (
        2, f"activeteleop info: {other} is not an MCAP file (no MCAP magic at its start)\n")
