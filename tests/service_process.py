"""A service started as its own process on loopback, joined by a Zenoh session of the test,
and an inbox of decoded messages: for the tests of single services (map, group)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from activeteleop.protocol.codec import Decoder
from activeteleop.services.runtime import zenoh_config

ROOT = Path(__file__).resolve().parents[1]


class Inbox:
    """Decoded messages of one key, with their arrival times."""

    def __init__(self, message_type) -> None:
        self.decoder = Decoder(message_type)
        self.lock = threading.Lock()
        self.got: list[tuple[float, object]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        msg = self.decoder(sample.payload, key=str(sample.key_expr))
        if msg is not None:
            with self.lock:
                self.got.append((time.monotonic(), msg))

    def since(self, t0: float) -> list:
        with self.lock:
            return [m for t, m in self.got if t >= t0]

    def wait_for(self, predicate, timeout_s: float, t0: float = 0.0, every=None):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if every is not None:
                every()
            found = [m for m in self.since(t0) if predicate(m)]
            if found:
                return found[-1]
            time.sleep(0.1)
        return None


@contextlib.contextmanager
def running_service(tmp_path: Path, service: str, settings: str):
    """(process, session, stderr file) of `activeteleop run SERVICE` with the settings file
    text `settings`, joined to a session of this process on loopback; the process and the
    session are ended whatever happens."""
    endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    config = tmp_path / f"{service}.toml"
    config.write_text(settings)
    env = dict(os.environ, **{zenoh_config.ENV_CONNECT: endpoint,
                              zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                              "ACTIVETELEOP_LOG": "warning"})
    for name in (zenoh_config.ENV_CONFIG, zenoh_config.ENV_ROUTER, zenoh_config.ENV_ROLE,
                 zenoh_config.ENV_PKI, zenoh_config.ENV_INSTANCE, zenoh_config.ENV_VEHICLE,
                 "ACTIVETELEOP_ATTACH"):
        env.pop(name, None)
    stderr = tmp_path / f"{service}.stderr"
    proc = None
    try:
        with open(stderr, "w") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "activeteleop", "run", service, "--config", str(config)],
                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)
        yield proc, session, stderr
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
        if proc is not None:
            proc.wait(timeout=10)
        session.close()


def stop_and_undeclare(proc: subprocess.Popen, stderr: Path, *declared) -> None:
    """End the service with SIGTERM, check it exits cleanly, and undeclare the test's
    subscribers and publishers (whatever happened)."""
    try:
        proc.terminate()
        assert proc.wait(timeout=10) == 0, stderr.read_text()[-2000:]
    finally:
        for d in declared:
            with contextlib.suppress(Exception):
                d.undeclare()
