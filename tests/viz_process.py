"""A real `activeteleop run viz` process on loopback Zenoh, for the viz tests."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import zenoh

from activeteleop.protocol import keys
from activeteleop.services.viz import service

ROOT = Path(__file__).resolve().parents[1]
V = "uav1"


def wait_alive(session, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    key = keys.liveliness_key(V, service.SERVICE)
    while time.monotonic() < deadline:
        if list(session.liveliness().get(key, timeout=0.5)):
            return True
        time.sleep(0.1)
    return False


class Lines:
    """The stdout of a process, line by line, read by a thread (so waits can time out)."""

    def __init__(self, stream) -> None:
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        for line in iter(stream.readline, ""):
            self.lines.put(line)

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match | None:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            self.seen.append(line)
            if m := re.search(pattern, line):
                return m
        return None


@contextlib.contextmanager
def running_viz(tmp_path: Path, settings: str = "") -> Iterator[tuple]:
    """(process, WebSocket port, stdout lines, Zenoh session, stderr file) of `activeteleop run
    viz` with these extra [viz] settings, joined to a session of this process on loopback; the
    process is killed at the end."""
    from activeteleop.services.runtime import zenoh_config

    endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    config = tmp_path / "viz.toml"
    config.write_text('[viz]\nhost = "127.0.0.1"\nport = 0\n' + settings)
    env = dict(os.environ, **{zenoh_config.ENV_CONNECT: endpoint,
                              zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                              zenoh_config.ENV_VEHICLE: V, "ACTIVETELEOP_LOG": "warning"})
    env.pop(zenoh_config.ENV_CONFIG, None)
    stderr = tmp_path / "viz.stderr"
    with open(stderr, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "activeteleop", "run", "viz", "--config", str(config)],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        lines = Lines(proc.stdout)
        m = lines.wait_for(r"viz: Foxglove WebSocket server on ws://127\.0\.0\.1:(\d+)", 30.0)
        assert m, f"no port: {lines.seen}, rc {proc.poll()}, {stderr.read_text()[-2000:]}"
        port = int(m.group(1))
        assert port > 0
        assert wait_alive(session, 20.0), "viz did not declare its liveliness token"
        yield proc, port, lines, session, stderr
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        session.close()
