"""Helpers shared by several test modules (imported as ``support``: pytest puts tests/ on the
path)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from activeteleop.protocol import codec, keys, messages
from activeteleop.services.runtime import run_state
from activeteleop.tools.launcher.stack import load_stack
from activeteleop.tools.launcher.supervisor import Supervisor

RAW_KEY = "someone/else/blob"


def embedded_message_class(schema_name: str, file_descriptor_set: bytes):
    """The message class named schema_name, built from a serialized FileDescriptorSet alone
    (an MCAP schema, a Foxglove channel's schema), not from this package's generated code."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(file_descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def bus_messages(n: int, vehicle: str = "uav1") -> list[tuple[str, bytes]]:
    """n (key, payload) on six keys (five typed, one raw: RAW_KEY), cycling through them."""
    st = {name: codec.HeaderStamper(name) for name in ("master", "uav-sim", "estimator", "vision")}
    out = []
    for i in range(n):
        t = 1_700_000_000_000_000_000 + i * 1_000_000
        kind = i % 6
        if kind == 0:
            key, msg = keys.key(vehicle, "master", "command"), messages.velocity_command(
                st["master"].header(t), [0.1 * i, -0.2])
        elif kind == 1:
            key, msg = keys.key(vehicle, "uav-sim", "velocity"), messages.velocity_measurement(
                st["uav-sim"].header(t), [0.01 * i, 0.5, 0.0], 0.01)
        elif kind == 2:
            key, msg = keys.key(vehicle, "estimator", "force"), messages.assistive_force(
                st["estimator"].header(t), [1.0, -1.0], [0.2, 0.1], 3)
        elif kind == 3:
            s = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
            key, msg = keys.key(vehicle, "vision", "bearings"), messages.bearings(
                st["vision"].header(t), [3, 7], s, image_seq=i)
        elif kind == 4:
            key, msg = keys.key(vehicle, "uav-sim", "gps"), messages.gps_fix(
                st["uav-sim"].header(t), [1.0, 2.0, 3.0 + i], 0.25)
        else:
            out.append((RAW_KEY, bytes([i % 256]) * (1 + i % 17)))
            continue
        out.append((key, codec.encode(msg)))
    return out


def examples(n: int) -> int:
    """A test's own max_examples, n at Hypothesis's default of 100 per test, scaled with the
    active profile (conftest.py), so that ``make test-deep`` searches every property harder."""
    from hypothesis import settings

    return max(1, round(n * settings.default.max_examples / 100))


def interrupt(proc, timeout_s: float = 10.0) -> None:
    """Stop a test's process as a user would (SIGINT), killing it if it does not exit."""
    import signal
    import subprocess

    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)


@contextlib.contextmanager
def launched_stack(path: Path, out_dir: Path, run_s: float, stop_timeout_s: float = 30.0
                   ) -> Iterator[tuple[Supervisor, zenoh.Session, list[str], Callable[[], None]]]:
    """The stack file at `path` run by a Supervisor on a thread (at most run_s), and a Zenoh
    session of the test joined to it: (supervisor, session, the launcher's lines, stop()).
    Whatever happens, the session is closed and the stack stopped within stop_timeout_s."""
    lines: list[str] = []
    sup = Supervisor(load_stack(path), out_dir=out_dir, echo=lines.append)
    runner = threading.Thread(target=lambda: sup.run(run_s), daemon=True)
    runner.start()

    def stop() -> None:
        sup.request_stop("test done")
        runner.join(timeout=stop_timeout_s)
        assert not runner.is_alive(), "the launcher did not stop"

    session = None
    try:
        deadline = time.monotonic() + 10
        while not sup.endpoints and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sup.endpoints, "the launcher did not open its Zenoh session"
        session = zenoh.open(sup.session_config("test"))
        yield sup, session, lines, stop
    finally:
        if session is not None:
            session.close()
        stop()


@contextlib.contextmanager
def up_process(stack: Path, run_dir: Path, *args: str, duration_s: float = 90.0
               ) -> Iterator[tuple[subprocess.Popen, dict, dict[str, str]]]:
    """`activeteleop up STACK` as a process of its own (its output dropped; `args` such as
    --out DIR appended), in an environment with no ACTIVETELEOP_ variable but the run folder
    run_dir: yields (the launcher, its run-state record once it is written, that
    environment). The launcher's process group is stopped whatever happens."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ACTIVETELEOP_")}
    env["ACTIVETELEOP_RUN_DIR"] = str(run_dir)
    launcher = subprocess.Popen([sys.executable, "-m", "activeteleop", "up", str(stack),
                                 "--duration", str(duration_s), *args], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not run_state.live(run_dir):
            time.sleep(0.1)
        records = run_state.live(run_dir)
        assert len(records) == 1, f"no run-state file from the launcher in {run_dir}"
        yield launcher, records[0], env
    finally:
        launcher.terminate()
        try:
            launcher.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
