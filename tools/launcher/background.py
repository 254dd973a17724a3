"""A small stack of real processes in a background thread, for tests and benchmarks that drive
one service against the others: the Supervisor, a Zenoh session that logs a few keys (Bus),
and the clean-up."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import zenoh

from activeteleop.protocol import codec, keys
from activeteleop.tools.launcher.stack import load_stack
from activeteleop.tools.launcher.supervisor import Supervisor

V = "uav1"


class Bus:
    """A Zenoh session of its own: the messages of a few keys, with their arrival times."""

    def __init__(self, config: zenoh.Config) -> None:
        self.session = zenoh.open(config)
        self.lock = threading.Lock()
        self.log: dict[str, list] = {}
        self._subs = []

    def follow(self, name: str, service: str, topic: str, mtype: type) -> None:
        key, decoder = keys.key(V, service, topic), codec.Decoder(mtype)
        self.log[name] = []

        def on_sample(sample) -> None:
            msg = decoder(sample.payload, key=key)
            if msg is not None:
                with self.lock:
                    self.log[name].append((time.monotonic(), msg))

        self._subs.append(self.session.declare_subscriber(key, on_sample))

    def since(self, name: str, t: float) -> list:
        with self.lock:
            return [(s, m) for s, m in self.log[name] if s >= t]

    def latest(self, name: str):
        with self.lock:
            return self.log[name][-1][1] if self.log[name] else None

    def wait(self, name: str, predicate, timeout_s: float):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.latest(name)
            if msg is not None and predicate(msg):
                return msg
            time.sleep(0.02)
        raise TimeoutError(f"{name}: no message satisfied the condition in {timeout_s} s; "
                           f"last {self.latest(name)}")

    def close(self) -> None:
        self.session.close()


@contextlib.contextmanager
def running_stack(tmp: Path, services: str, ready: str,
                  replace: dict[str, str] | None = None) -> Iterator[tuple]:
    """The services (TOML tables, with the words of `replace` replaced) running under a
    Supervisor until the launcher says `ready` is; yields (Supervisor, Bus, launcher lines)."""
    text = services
    for word, value in (replace or {}).items():
        text = text.replace(word, value)
    path = tmp / "stack.toml"
    path.write_text(f'name = "background"\nvehicle = "{V}"\nready_timeout_s = 30.0\n'
                    f'[env]\nPYTHONUNBUFFERED = "1"\n{text}')
    lines: list[str] = []
    sup = Supervisor(load_stack(path), out_dir=tmp / "out", echo=lines.append)
    runner = threading.Thread(target=lambda: sup.run(240.0), daemon=True)
    runner.start()
    bus = None
    try:
        deadline = time.monotonic() + 30
        while not any(f"{ready} is ready" in line for line in lines):
            if time.monotonic() > deadline or not runner.is_alive():
                raise RuntimeError(f"{ready} did not get ready:\n" + "\n".join(lines[-30:]))
            time.sleep(0.05)
        bus = Bus(sup.session_config("bus"))
        yield sup, bus, lines
    finally:
        if bus is not None:
            bus.close()
        sup.request_stop("done")
        runner.join(timeout=30)
    if runner.is_alive():
        raise RuntimeError("the stack did not stop within 30 s")


