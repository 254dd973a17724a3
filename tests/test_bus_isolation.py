"""A stack's bus is its user's alone (issue 25, docs/security.md): a process of another user
of the host, given the launcher's endpoint and every TCP listener of the stack (as TLS and as
plaintext TCP), and scouting by multicast, receives nothing and delivers nothing; the stack
listens on loopback only, and its key is its user's alone."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from support import up_process

from activeteleop.protocol import codec, keys
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import zenoh_config

NOBODY = 65534
LOOPBACK_HEX = "0100007F"       # 127.0.0.1 in /proc/net/tcp
PROBE = Path(__file__).with_name("intruder_probe.py")
STACK = """
name = "isolated"
[zenoh]
bus = "BUS"
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
"""


def _listening_tcp(pids: set[int]) -> list[tuple[str, int]]:
    """(address in hex, port) of the TCP sockets in LISTEN state held by any of these
    processes (/proc/net/tcp{,6})."""
    inodes = set()
    for pid in pids:
        fd_dir = Path(f"/proc/{pid}/fd")
        for fd in fd_dir.iterdir() if fd_dir.is_dir() else ():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    ports = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:
                address, port = fields[1].rsplit(":", 1)
                ports.append((address, int(port, 16)))
    return ports


def _tree(root: int) -> set[int]:
    """root and every process below it."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        ppid = int(text[text.rfind(")") + 2:].split()[1])
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        out.add(pid)
        todo.extend(children.get(pid, []))
    return out


@pytest.mark.skipif(os.geteuid() != 0, reason="another user's process needs root to start")
@pytest.mark.parametrize("bus", ["tls", "unix"])
def test_another_user_gets_nothing_from_the_bus_and_delivers_nothing(tmp_path, bus):
    run_dir = tmp_path / "run"
    stack = tmp_path / "isolated.toml"
    stack.write_text(STACK.replace("BUS", bus))
    with up_process(stack, run_dir) as (launcher, record, env), \
            zenoh.open(zenoh_config.attached_config(record, "test")) as session:   # its user
        states: list[pb.UavState] = []
        decode = codec.Decoder(pb.UavState)
        session.declare_subscriber(keys.key("uav1", "uav-sim", "state"),
                                   lambda s: states.append(decode(s.payload)))
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(states) < 50:
            time.sleep(0.1)
        assert len(states) >= 50, "the stack's own user does not see its bus"

        listening = _listening_tcp(_tree(launcher.pid))
        for path in (run_dir, Path(record["bus_dir"])):
            assert (path.stat().st_mode & 0o777) == 0o700 and path.stat().st_uid == 0
        if bus == "tls":
            assert len(listening) >= 2                # the launcher's and the uav-sim's
            assert {address for address, _ in listening} == {LOOPBACK_HEX}, listening
            assert (Path(record["tls"]).stat().st_mode & 0o777) == 0o700
            assert (Path(record["tls"]) / "local.key").stat().st_mode & 0o777 == 0o600
            assert not (Path(record["tls"]) / "ca.key").exists()   # nothing more is issued
        else:
            assert listening == [], f"the Unix bus listens on TCP: {listening}"
        endpoints = record["endpoints"] + [f"{proto}/127.0.0.1:{port}"
                                           for _, port in listening for proto in ("tls", "tcp")]
        before = len(states)
        probe = subprocess.run(
            ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups", "--",
             sys.executable, str(PROBE), "--seconds", "5", *endpoints],
            capture_output=True, text=True, timeout=60, cwd="/",
            env={k: v for k, v in env.items() if not k.startswith("ACTIVETELEOP_")})
        assert probe.returncode == 0, probe.stderr
        got = json.loads(probe.stdout.strip().splitlines()[-1])
        assert got["puts"] > 0, got                 # it really tried
        assert (got["samples"], got["tokens"], got["peers"]) == (0, 0, 0), got
        during = [m for m in states[before:] if m is not None]
        assert len(during) > 500, "the vehicle's state stopped during the probe"
        moving = [m for m in during if abs(m.velocity_mps.x) > 0.01]
        assert moving == [], "a command of the other user reached the vehicle"
