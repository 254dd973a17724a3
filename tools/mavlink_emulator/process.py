"""The emulator as a real process, for tests: `EmulatorProcess`.

``with EmulatorProcess("px4", "udpout:127.0.0.1:14540") as emu:`` starts
``python -m activeteleop.tools.mavlink_emulator`` with the same interpreter, waits for its
``ready`` line (raises with its stderr if it exits or does not get ready in time), reads its JSON
state lines in a thread (`EmulatorProcess.state`, `EmulatorProcess.wait_for`), and on exit
stops it: SIGTERM, then SIGKILL after ``stop_timeout_s``. `EmulatorProcess.kill` (SIGKILL, no
clean-up) and `EmulatorProcess.restart` (a new process: new clock, new sequence numbers, for
``udpout`` a new source port) are there to test a bridge's recovery.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import IO, Any

from activeteleop.tools.mavlink_emulator.vehicle import Home

State = dict[str, Any]


class EmulatorProcess:
    """One emulator subprocess; a context manager (see the module docstring)."""

    def __init__(self, flavour: str, url: str, *, system_id: int = 1, home: Home | None = None,
                 rate_hz: float = 50.0, guided_timeout_s: float | None = None,
                 state_interval_s: float = 0.1, extra_args: Sequence[str] = (),
                 ready_timeout_s: float = 10.0, stop_timeout_s: float = 3.0) -> None:
        self.flavour = flavour
        self.url = url
        home = home or Home()
        args = ["--flavour", flavour, "--url", url, "--system-id", str(system_id),
                "--home-lat", repr(home.lat_deg), "--home-lon", repr(home.lon_deg),
                "--home-alt", repr(home.alt_m), "--rate", repr(rate_hz),
                "--state-interval", repr(state_interval_s)]
        if guided_timeout_s is not None:
            args += ["--guided-timeout", repr(guided_timeout_s)]
        self.argv = [sys.executable, "-m", "activeteleop.tools.mavlink_emulator", *args,
                     *extra_args]
        self.ready_timeout_s = ready_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self._proc: subprocess.Popen[str] | None = None
        self._cond = threading.Condition()
        self._state: State | None = None
        self._ready: State | None = None
        self._stderr: collections.deque[str] = collections.deque(maxlen=200)
        self._threads: list[threading.Thread] = []

    # --- life cycle -----------------------------------------------------------------------
    def start(self) -> EmulatorProcess:
        """Start the process and wait for its ready line."""
        if self.running:
            raise RuntimeError("emulator already running")
        with self._cond:
            self._state = None
            self._ready = None
        self._stderr.clear()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                      bufsize=1, env=env)
        assert self._proc.stdout is not None and self._proc.stderr is not None
        self._threads = [
            threading.Thread(target=self._read_stdout, args=(self._proc.stdout,), daemon=True),
            threading.Thread(target=self._read_stderr, args=(self._proc.stderr,), daemon=True),
        ]
        for th in self._threads:
            th.start()
        deadline = time.monotonic() + self.ready_timeout_s
        with self._cond:
            while self._ready is None:
                left = deadline - time.monotonic()
                if self._proc.poll() is not None or left <= 0:
                    break
                self._cond.wait(min(left, 0.1))
        if self._ready is None:
            why = "exited" if self._proc.poll() is not None else "did not get ready"
            self.kill()
            raise RuntimeError(f"emulator {why}: {' '.join(self.argv)}\n{self.stderr_tail()}")
        return self

    def stop(self) -> int | None:
        """SIGTERM, wait up to ``stop_timeout_s``, then SIGKILL; returns the exit status."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(self.stop_timeout_s)
        self._join()
        return proc.returncode

    def kill(self) -> int | None:
        """SIGKILL (no clean exit), as a crash; returns the exit status."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.kill()
            proc.wait(self.stop_timeout_s)
        self._join()
        return proc.returncode

    def restart(self, *, kill: bool = False) -> EmulatorProcess:
        """Stop (or kill) the process and start a new one."""
        if kill:
            self.kill()
        else:
            self.stop()
        return self.start()

    def _join(self) -> None:
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads = []

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # --- observation ------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """Whether the process is alive."""
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        """The process id, None before start."""
        return None if self._proc is None else self._proc.pid

    @property
    def returncode(self) -> int | None:
        """The exit status once it has exited."""
        return None if self._proc is None else self._proc.poll()

    @property
    def ready_info(self) -> State | None:
        """The ready line: ``local`` (HOST:PORT of its socket), ``url``, ``pid``, ..."""
        with self._cond:
            return self._ready

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) of the emulator's socket, if it reported one."""
        info = self.ready_info
        if not info or not info.get("local"):
            return None
        host, port = str(info["local"]).rsplit(":", 1)
        return host, int(port)

    def state(self) -> State | None:
        """The newest state line (`vehicle.Vehicle.snapshot` plus time_boot_ms, lat, lon, alt)."""
        with self._cond:
            return self._state

    def wait_for(self, predicate: Callable[[State], bool], timeout_s: float) -> State:
        """The first new-or-current state satisfying ``predicate``; TimeoutError otherwise."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self._state is not None and predicate(self._state):
                    return self._state
                left = deadline - time.monotonic()
                if left <= 0 or not self.running:
                    raise TimeoutError(f"emulator state not reached; last: {self._state}")
                self._cond.wait(min(left, 0.1))

    def stderr_tail(self) -> str:
        """The last lines the process wrote to stderr."""
        return "".join(self._stderr)

    # --- readers --------------------------------------------------------------------------
    def _read_stdout(self, stream: IO[str]) -> None:
        for line in stream:
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if not isinstance(obj, dict):
                continue
            with self._cond:
                if obj.get("event") == "ready":
                    self._ready = obj
                else:
                    self._state = obj
                self._cond.notify_all()

    def _read_stderr(self, stream: IO[str]) -> None:
        for line in stream:
            self._stderr.append(line)
