"""Finding a running stack without environment variables (services/runtime/run_state.py): the
launcher's run-state file, `topic list|hz|echo`, and the tools that say so when no stack runs."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

from activeteleop.services.recorder.recorder import McapRecorder
from activeteleop.services.runtime import run_state
from activeteleop.tools.launcher.stack import parse_stack
from activeteleop.tools.launcher.supervisor import Supervisor


def test_a_run_file_is_this_users_and_a_dead_launchers_is_removed(tmp_path):
    live = run_state.write(tmp_path, {"stack": "sim", "pid": os.getpid(), "endpoints": ["e"]})
    assert live.name == f"sim-{os.getpid()}.json" and (live.stat().st_mode & 0o777) == 0o600
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = run_state.write(tmp_path, {"stack": "old", "pid": dead.pid})
    (tmp_path / "junk.json").write_text("{not json")
    records = run_state.live(tmp_path)
    assert [r["stack"] for r in records] == ["sim"]
    assert not stale.exists() and not (tmp_path / "junk.json").exists()
    run_state.remove(live)
    assert run_state.live(tmp_path) == [] and run_state.live(tmp_path / "none") == []


def test_the_stack_to_join_is_the_only_one_or_the_one_named():
    a, b = {"stack": "sim", "pid": 1}, {"stack": "console", "pid": 2}
    assert run_state.choose([], None) is None
    assert run_state.choose([a], None) is a
    assert run_state.choose([a, b], "console") is b
    with pytest.raises(ValueError, match=r"several stacks run \(sim \(pid 1\), console \(pid 2\)"
                                         r"\): choose one with --stack NAME"):
        run_state.choose([a, b], None)
    with pytest.raises(ValueError, match=r"no running stack 'px4' \(running: sim, console\)"):
        run_state.choose([a, b], "px4")
    assert run_state.run_dir({"ACTIVETELEOP_RUN_DIR": "/x"}) == run_state.Path("/x")
    assert run_state.run_dir({"XDG_RUNTIME_DIR": "/run/user/7"}) == run_state.Path(
        "/run/user/7/activeteleop")


def _cli(*args, env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "activeteleop", *args], capture_output=True,
                          text=True, timeout=60, env=env)


def _bare_env(run_dir) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ACTIVETELEOP_")}
    return dict(env, ACTIVETELEOP_RUN_DIR=str(run_dir))


STACK = """
name = "finder"
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
"""


def test_tools_started_by_hand_find_the_running_stack_and_say_when_there_is_none(
        tmp_path, monkeypatch):
    env = _bare_env(tmp_path / "run")
    monkeypatch.setenv("ACTIVETELEOP_RUN_DIR", env["ACTIVETELEOP_RUN_DIR"])   # the launcher's
    sup = Supervisor(parse_stack(STACK, tmp_path / "finder.toml"), echo=lambda _: None)
    runner = threading.Thread(target=lambda: sup.run(60.0), daemon=True)
    runner.start()
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not run_state.live(tmp_path / "run"):
            time.sleep(0.1)
        (record,) = run_state.live(tmp_path / "run")
        assert record["stack"] == "finder" and record["endpoints"] == sup.connect_endpoints()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not sup.events_of("uav-sim", "ready"):
            time.sleep(0.1)
        listed = _cli("topic", "list", "--seconds", "1", env=env)
        assert listed.returncode == 0, listed.stderr
        assert "activeteleop/v1/uav1/uav-sim/state" in listed.stdout
        hz = _cli("topic", "hz", "uav-sim/state", "--seconds", "1.5", env=env)
        assert hz.returncode == 0 and "activeteleop/v1/uav1/uav-sim/state:" in hz.stdout
        rate = float(hz.stdout.split(",")[-1].split()[0])
        assert 100 < rate < 300                              # uav-sim's 200 Hz state
        echo = _cli("topic", "echo", "uav-sim/state", env=env)
        assert echo.returncode == 0 and "velocity_mps" in echo.stdout
    finally:
        sup.request_stop("test done")
        runner.join(timeout=30)
    assert run_state.live(tmp_path / "run") == []             # removed at exit
    no_stack = "no running stack found"
    recording = tmp_path / "flight.mcap"
    rec = McapRecorder(recording)
    rec.write("activeteleop/v1/uav1/master/command", b"", log_time_ns=1)
    rec.close()
    for args in (("topic", "list"), ("record", "--out", str(tmp_path / "x.mcap")),
                 ("vehicle", "arm", "--wait", "0.1"), ("replay", str(recording), "--wait", "1")):
        done = _cli(*args, env=env)
        assert done.returncode == 1 and no_stack in done.stderr, (args, done.stderr)
    assert not (tmp_path / "x.mcap").exists()
