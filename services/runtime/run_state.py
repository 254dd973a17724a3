"""Where the running stacks are, so that a tool started by hand finds one (issue 14).

A launcher leaves one file per run in the user's run folder, ``<stack>-<pid>.json`` (mode
0600): the stack's name and vehicle (``vehicles``: every vehicle of its services too), the
launcher's pid and the Zenoh endpoints its services connect to (or, on a host of a two-host
deployment, its router's local endpoint, role and certificate folder). It removes the file at
exit; a file whose launcher is gone is stale and is removed by the next reader.

A tool with none of the Zenoh environment variables set (``ACTIVETELEOP_ZENOH_CONNECT``, ...)
attaches to the one running stack, or to the one named by ``ACTIVETELEOP_ATTACH`` (the CLI's
``--stack NAME``) when several run.

A stack's bus lives in a folder of its own beside its file, ``<stack>-<pid>.bus/`` (mode
0700, removed by the launcher at exit): the Unix sockets of the launcher and of each service
(zenoh_config.py). A service started by hand alone listens on ``alone-<service>-<pid>.sock``
in the run folder itself. The run folder is made 0700 and refused when it is another user's
or open to others (run_folder), so the file system is what keeps other users off the bus.

The run folder: ``ACTIVETELEOP_RUN_DIR``, else ``$XDG_RUNTIME_DIR/activeteleop``, else
``<tmp>/activeteleop-<uid>``.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

import zenoh

ENV_RUN_DIR = "ACTIVETELEOP_RUN_DIR"
ENV_ATTACH = "ACTIVETELEOP_ATTACH"
NO_STACK = ("no running stack found: start one (activeteleop up ...), or set "
            "ACTIVETELEOP_ZENOH_CONNECT to a launcher's endpoint")


def wait_for_peer(session: zenoh.Session, timeout_s: float = 3.0) -> bool:
    """Whether the session reaches another Zenoh node (a peer or a router) within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if list(session.info.peers_zid()) or list(session.info.routers_zid()):
            return True
        time.sleep(0.05)
    return False


def run_dir(env: Mapping[str, str] | None = None) -> Path:
    env = os.environ if env is None else env
    if env.get(ENV_RUN_DIR):
        return Path(env[ENV_RUN_DIR])
    if env.get("XDG_RUNTIME_DIR"):
        return Path(env["XDG_RUNTIME_DIR"]) / "activeteleop"
    return Path(tempfile.gettempdir()) / f"activeteleop-{os.getuid()}"


#: The longest path of a Unix socket (sun_path holds 108 bytes with its terminating NUL).
SOCKET_PATH_MAX = 107
#: Room left in a bus folder's path for a socket's name (``<service>-<instance>.sock``).
SOCKET_NAME_ROOM = 48


class RunFolderError(OSError):
    """A run folder that is not this user's alone (another owner, or open to others)."""


def run_folder(env: Mapping[str, str] | None = None) -> Path:
    """The run folder (run_dir), made 0700 if missing; RunFolderError when it belongs to
    another user or others may enter it (a bus there would be theirs to join)."""
    folder = run_dir(env)
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    info = folder.stat()
    if info.st_uid != os.getuid():
        raise RunFolderError(f"{folder}: the run folder belongs to uid {info.st_uid}, not to "
                             f"this user (uid {os.getuid()}); set {ENV_RUN_DIR}")
    if stat.S_IMODE(info.st_mode) & 0o077:
        os.chmod(folder, 0o700)
    return folder


def bus_dir(stack: str, pid: int, env: Mapping[str, str] | None = None) -> Path:
    """A new 0700 folder for the sockets of one run's bus: ``<stack>-<pid>.bus`` in the run
    folder, or, when that path leaves too little room for a socket's name, a new folder of
    tempfile.mkdtemp (0700 too)."""
    folder = run_folder(env) / f"{stack}-{pid}.bus"
    if len(str(folder)) + SOCKET_NAME_ROOM > SOCKET_PATH_MAX:
        return Path(tempfile.mkdtemp(prefix=f"activeteleop-{stack[:16]}-"))
    shutil.rmtree(folder, ignore_errors=True)   # a pid reused after a crash
    folder.mkdir(mode=0o700)
    return folder


def remove_bus_dir(folder: Path | None) -> None:
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def alone_socket(service: str, env: Mapping[str, str] | None = None) -> Path | None:
    """Where a service alone on a bus of its own listens (module docstring), or None when the
    run folder cannot be used or the path would be too long for a socket."""
    try:
        folder = run_folder(env)
    except OSError:
        return None
    path = folder / f"alone-{service}-{os.getpid()}.sock"
    return path if len(str(path)) <= SOCKET_PATH_MAX else None


def write(folder: Path, record: dict) -> Path:
    """The run's file (record holds at least stack and pid), readable by this user only."""
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = folder / f"{record['stack']}-{record['pid']}.json"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump(record, fh)
    return path


def remove(path: Path | None) -> None:
    if path is not None:
        path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:           # another user's process: alive, not ours to judge
        return True
    return True


def live(folder: Path) -> list[dict]:
    """The records of running launchers, by stack name; stale and unreadable files removed."""
    out = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else ():
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
            pid = int(record["pid"])
        except (OSError, ValueError, KeyError, TypeError):
            remove(path)
            continue
        if _alive(pid):
            out.append(record)
        else:
            remove(path)
    return sorted(out, key=lambda r: (r["stack"], r["pid"]))


def choose(records: list[dict], name: str | None) -> dict | None:
    """The record to attach to: the one named, or the only one; None when none runs;
    ValueError when the name matches none or several run and none is named."""
    if name:
        named = [r for r in records if r["stack"] == name]
        if not named:
            running = ", ".join(r["stack"] for r in records) or "none"
            raise ValueError(f"no running stack {name!r} (running: {running})")
        return named[-1]
    if len(records) > 1:
        names = ", ".join(f"{r['stack']} (pid {r['pid']})" for r in records)
        raise ValueError(f"several stacks run ({names}): choose one with --stack NAME")
    return records[0] if records else None


def attach(env: Mapping[str, str] | None = None) -> dict | None:
    """The running stack a tool should join (module docstring), or None."""
    env = os.environ if env is None else env
    return choose(live(run_dir(env)), env.get(ENV_ATTACH) or None)
