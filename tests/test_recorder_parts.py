"""A recorder killed and restarted keeps the earlier file readable and writes the next part of
the same recording, which info, plot and replay read as one flight (issue 25)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from support import launched_stack

from activeteleop.services.recorder.service import recording_plan
from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.recording import info as mcap_info
from activeteleop.tools.recording import mcap_io

STACK = """
name = "parts"
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
[services.recorder]
command = "{python} -m activeteleop run recorder"
restart = "on-failure"
backoff = { initial_s = 0.2, factor = 1.0, max_s = 0.2 }
"""


def test_a_restarted_recorder_goes_on_in_the_next_part(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    env = {zenoh_config.ENV_STATE_DIR: str(state), zenoh_config.ENV_SERVICE: "recorder"}
    wanted = tmp_path / "recording.mcap"
    first = recording_plan(wanted, rotating=False, env=env)
    assert (first.base, first.part, first.path) == (wanted, 0, wanted)
    assert json.loads((state / "recorder-recorder.json").read_text()) == {"base": str(wanted)}
    wanted.write_bytes(b"")                                   # what the first run wrote
    again = recording_plan(wanted, rotating=False,
                           env={**env, zenoh_config.ENV_REPLACES: "0123abcd"})
    assert (again.part, again.path.name) == (1, "recording-0001.mcap")
    again.path.write_bytes(b"")
    third = recording_plan(wanted, rotating=True, env={**env, zenoh_config.ENV_REPLACES: "x1"})
    assert (third.part, third.path) == (2, wanted)           # rotating: from -0002 on
    fresh = recording_plan(wanted, rotating=False, env=env)  # not a restart: a new recording
    assert fresh.part == 0 and fresh.path.name == "recording.1.mcap"


def test_a_killed_recorder_leaves_a_flight_in_two_readable_parts(tmp_path):
    path = tmp_path / "parts.toml"
    path.write_text(STACK)
    out = tmp_path / "out"
    with launched_stack(path, out, 60.0) as (sup, _session, lines, stop):
        deadline = time.monotonic() + 30
        while not sup.events_of("recorder", "ready") and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(3.0)
        os.kill(sup.pids["recorder"][-1], signal.SIGKILL)
        deadline = time.monotonic() + 30
        while len(sup.events_of("recorder", "ready")) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(sup.events_of("recorder", "ready")) == 2, lines[-20:]
        time.sleep(3.0)
        stop()
    files = mcap_io.recording_files(out / "recording.mcap")
    assert [f.name for f in files] == ["recording.mcap", "recording-0001.mcap"]
    summary = mcap_info.info(out / "recording.mcap")
    assert summary["files"] == [str(f) for f in files] and not summary["complete"]
    first, report = mcap_io.read_messages(files[:1])
    assert first and not report.complete                     # killed: read to its last chunk
    states = [m for m in mcap_io.iter_messages(out / "recording.mcap")
              if m.key.endswith("uav-sim/state")]
    assert summary["duration_s"] > 5.0 and len(states) > 4 * 200
    printed = subprocess.run([sys.executable, "-m", "activeteleop", "info",
                              str(out / "recording.mcap")], capture_output=True, text=True,
                             timeout=60)
    assert printed.returncode == 0 and "in 2 parts" in printed.stdout, printed.stderr
    plotted = subprocess.run([sys.executable, "-m", "activeteleop", "plot",
                              str(out / "recording.mcap"), "--out", str(tmp_path / "plots")],
                             capture_output=True, text=True, timeout=120)
    assert plotted.returncode == 0, plotted.stderr
    assert Path(tmp_path / "plots" / "summary.json").is_file()
