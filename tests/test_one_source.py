"""One vehicle, one source (issue 25), with real processes: a second simulator started by hand
beside a running stack runs alone on a bus of its own; told to join, it refuses with exit 2
and one line naming the running one, and the launcher logs the attempt; a forged command of
another instance is dropped by the vehicle, which follows its own master."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from support import bus_messages, up_process

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.recorder.recorder import McapRecorder
from activeteleop.services.runtime import zenoh_config

STACK = """
name = "one"
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
[services.master]
command = "{python} -m activeteleop run master --config MASTER"
depends_on = ["uav-sim"]
"""


class States:
    """Every UavState of the bus, decoded, with its arrival time."""

    def __init__(self) -> None:
        self.decode = codec.Decoder(pb.UavState)
        self.lock = threading.Lock()
        self.got: list[tuple[float, pb.UavState]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        msg = self.decode(sample.payload)
        if msg is not None:
            with self.lock:
                self.got.append((time.monotonic(), msg))

    def since(self, t0: float) -> list[pb.UavState]:
        with self.lock:
            return [m for t, m in self.got if t >= t0]


def _stack_file(tmp: Path) -> Path:
    (tmp / "master.toml").write_text('[master]\noperator = "released"\nrealtime = false\n')
    stack = tmp / "one.toml"
    stack.write_text(STACK.replace("MASTER", str(tmp / "master.toml")))
    return stack


def _second_uav_sim(tmp: Path, env: dict, *args: str) -> subprocess.Popen:
    (tmp / "far.toml").write_text("[uav-sim]\nstart_x = 100.0\nrealtime = false\n")
    return subprocess.Popen([sys.executable, "-m", "activeteleop", "run", "uav-sim",
                             "--config", str(tmp / "far.toml"), *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _stop(proc: subprocess.Popen) -> tuple[str, str]:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        return proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()


def test_a_second_simulator_never_feeds_the_running_stack(tmp_path):
    with up_process(_stack_file(tmp_path), tmp_path / "run", "--out", str(tmp_path / "out")
                    ) as (_, record, env), \
            zenoh.open(zenoh_config.attached_config(record, "test")) as session:
        states = States()
        session.declare_subscriber(keys.key("uav1", "uav-sim", "state"), states)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(states.since(0)) < 100:
            time.sleep(0.1)
        own = states.since(0)[-1].header
        assert own.source == "uav-sim" and len(own.instance) == 8

        # alone: a bus of its own, said on its first line; not a sample reaches the stack
        t0 = time.monotonic()
        alone = _second_uav_sim(tmp_path, env)
        time.sleep(6.0)
        out, err = _stop(alone)
        assert err.splitlines()[0].startswith("uav-sim: alone on a bus of its own (listening "
                                              "on unixsock-stream/"), err
        seen = states.since(t0)
        assert len(seen) > 500
        assert {(m.header.source, m.header.instance) for m in seen} == {
            (own.source, own.instance)}
        assert max(abs(m.position_m.x) for m in seen) < 1.0

        # told to join: exit 2, one line naming the running producer, the launcher says so
        t0 = time.monotonic()
        joining = _second_uav_sim(tmp_path, env, "--stack", "one")
        try:
            code = joining.wait(timeout=30)
        finally:
            out, err = _stop(joining)
        assert code == 2, err
        (line,) = [ln for ln in err.splitlines() if ln.startswith("activeteleop run uav-sim:")]
        assert (f"uav1's uav-sim/state is already produced by uav-sim (host "
                f"{os.uname().nodename}") in line
        assert f"stack one, instance {own.instance})" in line
        assert all(m.header.instance == own.instance for m in states.since(t0))
        log = (tmp_path / "out" / "launcher.log").read_text()
        assert "a producer from outside this stack claimed uav1/uav-sim/state: uav-sim" in log

        # a forged command (a valid message of another instance, put without a claim) is
        # dropped: the vehicle holds still under its own master's zero command
        key = keys.key("uav1", "master", "command")
        stamper = codec.HeaderStamper("master", instance="forged01")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0:
            msg = messages.velocity_command(stamper.header(time.time_ns()), [5.0, 0.0])
            session.put(key, codec.encode(msg), encoding=codec.encoding(pb.VelocityCommand))
            time.sleep(0.02)
        during = states.since(t0)
        assert len(during) > 300
        assert max(float(np.hypot(m.velocity_mps.x, m.velocity_mps.y)) for m in during) < 0.01
        uav_log = (tmp_path / "out" / "logs" / "uav-sim.log").read_text()
        assert "foreign-source" in uav_log and "from master/forged01" in uav_log

        # a replay into the running vehicle's id is refused; into an id of its own it plays
        recording = tmp_path / "old.mcap"
        rec = McapRecorder(recording, chunk_size=4096)
        for i, (key, payload) in enumerate(bus_messages(60)):
            rec.write(key, payload, 1_700_000_000_000_000_000 + i * 10_000_000)
        rec.close()
        replay = [sys.executable, "-m", "activeteleop", "replay", str(recording), "--quiet"]
        refused = subprocess.run(replay, env=env, capture_output=True, text=True, timeout=60)
        assert refused.returncode == 2, refused.stderr
        assert "already produced by" in refused.stderr and "--remap" in refused.stderr
        remapped = subprocess.run(
            [*replay, "--remap", "activeteleop/v1/uav1=activeteleop/v1/uav9"], env=env,
            capture_output=True, text=True, timeout=60)
        assert remapped.returncode == 0, remapped.stderr
        assert "published 60 messages" in remapped.stdout
