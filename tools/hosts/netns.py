"""Two test hosts on one machine: network namespaces joined by a veth pair (iproute2), the link
optionally shaped with tbf, and everything removed on close, also after SIGINT.

    with TwoHosts("at") as hosts:                 # namespaces at-ground-<pid>, at-vehicle-<pid>
        hosts.shape(rate="20mbit")
        proc = hosts.popen("vehicle", [sys.executable, "-m", "activeteleop", "up", ...])
        hosts.cut(); hosts.restore()              # the link down and up again

Needs CAP_NET_ADMIN (root in the sandbox): `ip netns add` refuses otherwise, with its message.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

ADDRESSES = {"ground": "10.77.0.1", "vehicle": "10.77.0.2"}
PREFIX_LEN = 24


class NetnsError(RuntimeError):
    """A namespace, a veth or a qdisc could not be made (the command and its message)."""


def ip(*args: str, netns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    """`ip [-n netns] args...`, raising NetnsError with ip's own message on failure."""
    argv = ["ip", *(["-n", netns] if netns else []), *args]
    done = subprocess.run(argv, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise NetnsError(f"{' '.join(argv)}: {done.stderr.strip() or done.returncode}")
    return done


def tc(*args: str, netns: str, check: bool = True) -> subprocess.CompletedProcess:
    argv = ["ip", "netns", "exec", netns, "tc", *args]
    done = subprocess.run(argv, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise NetnsError(f"tc {' '.join(args)} in {netns}: {done.stderr.strip()}")
    return done


@dataclass
class TwoHosts:
    """The ground and vehicle hosts (module docstring)."""

    tag: str = "at"
    names: dict[str, str] = field(default_factory=dict)
    veth: dict[str, str] = field(default_factory=dict)
    _procs: list[subprocess.Popen] = field(default_factory=list)

    def __post_init__(self) -> None:
        suffix = f"{os.getpid() % 100000}"
        self.names = {role: f"{self.tag}-{role}-{suffix}" for role in ADDRESSES}
        self.veth = {"ground": f"{self.tag}g{suffix}", "vehicle": f"{self.tag}v{suffix}"}

    def __enter__(self) -> TwoHosts:
        try:
            self.create()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def create(self) -> None:
        for ns in self.names.values():
            ip("netns", "add", ns)
            ip("link", "set", "lo", "up", netns=ns)
        ip("link", "add", self.veth["ground"], "type", "veth", "peer", "name", self.veth["vehicle"])
        for role, ns in self.names.items():
            dev = self.veth[role]
            ip("link", "set", dev, "netns", ns)
            ip("addr", "add", f"{ADDRESSES[role]}/{PREFIX_LEN}", "dev", dev, netns=ns)
            ip("link", "set", dev, "up", netns=ns)

    def shape(self, rate: str, burst: str = "64kb", latency: str = "50ms") -> None:
        """tbf on both ends of the veth: `rate` (tc's units, e.g. 20mbit) each way."""
        for role, ns in self.names.items():
            tc("qdisc", "replace", "dev", self.veth[role], "root", "tbf", "rate", rate,
               "burst", burst, "latency", latency, netns=ns)

    def cut(self) -> None:
        """The link goes down (both ends): what crosses it is lost, as on a radio outage."""
        for role, ns in self.names.items():
            ip("link", "set", self.veth[role], "down", netns=ns)

    def restore(self) -> None:
        for role, ns in self.names.items():
            ip("link", "set", self.veth[role], "up", netns=ns)

    def argv(self, role: str, command: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.names[role], *command]

    def popen(self, role: str, command: Sequence[str], env: Mapping[str, str] | None = None,
              **kwargs: object) -> subprocess.Popen:
        """A process on `role`'s host, in its own process group; stopped on close."""
        proc = subprocess.Popen(self.argv(role, command), env=dict(env) if env else None,
                                start_new_session=True, **kwargs)  # type: ignore[arg-type]
        self._procs.append(proc)
        return proc

    def run(self, role: str, command: Sequence[str], env: Mapping[str, str] | None = None,
            timeout: float = 30.0) -> subprocess.CompletedProcess:
        return subprocess.run(self.argv(role, command), env=dict(env) if env else None,
                              capture_output=True, text=True, timeout=timeout)

    def stop(self, proc: subprocess.Popen, timeout_s: float = 10.0) -> int | None:
        """SIGINT to the process group, then SIGKILL after `timeout_s`."""
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGKILL, 2.0)):
            if proc.poll() is not None:
                break
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            deadline = time.monotonic() + wait
            while proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
        return proc.poll()

    def close(self) -> None:
        """Stop every process started here and remove the namespaces (the veth goes with them)."""
        for proc in reversed(self._procs):
            self.stop(proc)
        self._procs.clear()
        for ns in self.names.values():
            ip("netns", "del", ns, check=False)
        for dev in self.veth.values():
            ip("link", "del", dev, check=False)


def leftover_namespaces(tag: str) -> list[str]:
    """Namespaces of this tag that still exist (`ip netns list`)."""
    out = ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.startswith(f"{tag}-")]
