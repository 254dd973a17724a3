"""Zenoh session configuration for the launcher and for the services it starts.

The bus of a stack on one host (no router, no multicast; docs/security.md):

- The launcher makes a CA and a certificate (``local``, for 127.0.0.1) for the run, in a folder
  of its own inside the user's run folder (``<run folder>/<stack>-<pid>.bus/pki``, 0700: its
  key 0600), and opens a Zenoh **peer** session listening on ``tls/127.0.0.1:<free port>``
  with mutual TLS: a process without the run's key cannot open a link, and only the user can
  read it. ``[zenoh] bus = "unix"`` puts the bus on Unix-domain sockets in that folder instead
  (the file system keeps the others out); a stack file may list other endpoints instead
  (``[zenoh] listen``; a plaintext ``tcp/`` one is reachable by every local user, and the
  launcher says so).
- Every service it starts gets ``ACTIVETELEOP_ZENOH_CONNECT`` (the launcher's endpoints),
  ``ACTIVETELEOP_ZENOH_LISTEN`` (an endpoint of its own: ``tls/127.0.0.1:0``, or a socket in
  the run's folder) and ``ACTIVETELEOP_ZENOH_TLS`` (the run's certificates) in its
  environment. A service builds its session with :func:`config_from_env` (or
  :func:`open_session`): peer mode, multicast scouting off, gossip scouting on.
- Gossip through the launcher tells each peer the others' locators, so the services end up in a
  full mesh and keep talking to each other even if the launcher's session goes away.

Environment variables read by :func:`config_from_env`:

``ACTIVETELEOP_ZENOH_CONFIG``
    a Zenoh JSON5 configuration file used as the base (multi-host deployments); without it the
    base is the peer configuration above.
``ACTIVETELEOP_ZENOH_CONNECT``
    comma-separated endpoints to connect to (added to the base's).
``ACTIVETELEOP_ZENOH_LISTEN``
    comma-separated endpoints to listen on (replace the base's); default: beside the first
    endpoint connected to (default_listen).
``ACTIVETELEOP_ZENOH_TLS``
    the folder of a run's certificates: every link mutual TLS with them.

``ACTIVETELEOP_ZENOH_ROUTER``, ``ACTIVETELEOP_ROLE``, ``ACTIVETELEOP_PKI``
    set together by a launcher that is its host's router (runtime/host_router.py): the service
    is a client of that router over mutual TLS with the role's certificate, and the three
    variables above are not used.

Joining is explicit (issue 25): with none of them set, a **tool** that reads or sends an
explicit operator command (``attach=True``: topic, record, vehicle, replay) joins the running
stack that a launcher announced in the user's run folder (runtime/run_state.py), the one named
by ``ACTIVETELEOP_ATTACH`` (the CLI's ``--stack NAME``) among several; a **service** joins one
only when named so. A service told nothing opens a bus of its own (:func:`session_plan` says
which), so that a simulator or a bridge started by hand beside a flight never feeds it.

This module depends only on the standard library and ``zenoh`` so that services can import it.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import zenoh

ENV_CONFIG = "ACTIVETELEOP_ZENOH_CONFIG"
ENV_CONNECT = "ACTIVETELEOP_ZENOH_CONNECT"
ENV_LISTEN = "ACTIVETELEOP_ZENOH_LISTEN"
ENV_ROUTER = "ACTIVETELEOP_ZENOH_ROUTER"
#: The folder of a run's own CA and certificate (role LOCAL_ROLE): every link mutual TLS.
ENV_TLS = "ACTIVETELEOP_ZENOH_TLS"
#: The certificate's name of every process of a one-host stack.
LOCAL_ROLE = "local"
ENV_ROLE = "ACTIVETELEOP_ROLE"
ENV_PKI = "ACTIVETELEOP_PKI"
#: Set by the launcher for each service: the vehicle id, the service's name, the stack's name and
#: the output folder (absent when the launcher has none).
ENV_VEHICLE = "ACTIVETELEOP_VEHICLE"
ENV_SERVICE = "ACTIVETELEOP_SERVICE"
ENV_STACK = "ACTIVETELEOP_STACK"
ENV_OUT = "ACTIVETELEOP_OUT"
#: Set by the launcher: the run's private folder (0700, removed at the run's end), where a
#: service keeps what its restart resumes from (the estimator's checkpoint, the recorder's
#: parts).
ENV_STATE_DIR = "ACTIVETELEOP_STATE_DIR"
#: Set by the launcher for each start of a service: a nonce its liveliness token carries
#: (keys.liveliness_key), so a late loss of an earlier instance's token is not the new one's.
ENV_INSTANCE = "ACTIVETELEOP_INSTANCE"
#: Set by the launcher for a restart: the instance it replaces, whose claims the new one may
#: find still live for a moment (services/runtime/producers.py).
ENV_REPLACES = "ACTIVETELEOP_REPLACES"

LOOPBACK = "127.0.0.1"
LOOPBACK_LISTEN: tuple[str, ...] = (f"tcp/{LOOPBACK}:0",)
TLS_LISTEN: tuple[str, ...] = (f"tls/{LOOPBACK}:0",)
UNIX_PROTO = "unixsock-stream"


def split_endpoints(text: str | None) -> list[str]:
    """'a, b,,c' -> ['a', 'b', 'c']; None or '' -> []."""
    if not text:
        return []
    return [part.strip() for part in text.split(",") if part.strip()]


def unix_endpoint(path: str | Path) -> str:
    """The locator of a Unix-domain stream socket at path (absolute)."""
    return f"{UNIX_PROTO}/{Path(path)}"


def is_unix(endpoint: str) -> bool:
    return endpoint.startswith(f"{UNIX_PROTO}/")


def is_plaintext_tcp(endpoint: str) -> bool:
    """Whether endpoint is a TCP (or UDP) listener without TLS: any local user can reach it."""
    return endpoint.split("/", 1)[0] in ("tcp", "udp")


def check_endpoint(endpoint: str) -> None:
    """ValueError unless endpoint is <proto>/<host>:<port> or unixsock-stream/<absolute path>."""
    if is_unix(endpoint):
        if not Path(endpoint[len(UNIX_PROTO) + 1:]).is_absolute():
            raise ValueError(f"endpoint {endpoint!r}: a Unix socket needs an absolute path")
        return
    endpoint_host_port(endpoint)


def endpoint_host_port(endpoint: str) -> tuple[str, str, int]:
    """('tcp', '127.0.0.1', 7447) of 'tcp/127.0.0.1:7447' (IPv6 hosts in brackets)."""
    proto, sep, address = endpoint.partition("/")
    address = address.split("#", 1)[0].split("?", 1)[0]
    host, colon, port = address.rpartition(":")
    if not sep or not colon or not host or not port.isdigit():
        raise ValueError(f"endpoint {endpoint!r} is not of the form <proto>/<host>:<port>")
    return proto, host.strip("[]"), int(port)


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that is free on `host` right now (the OS picks it)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def resolve_endpoint(endpoint: str) -> str:
    """Port 0 of a tcp endpoint replaced by a free port, so others can be told where to connect."""
    if is_unix(endpoint):
        return endpoint
    proto, host, port = endpoint_host_port(endpoint)
    if port != 0 or proto not in ("tcp", "tls"):
        return endpoint
    shown = f"[{host}]" if ":" in host else host
    return f"{proto}/{shown}:{free_port(host)}"


#: peer_config's default listen: beside what it connects to (default_listen).
AUTO_LISTEN = ("auto",)


def default_listen(connect: Iterable[str], name: str = "peer") -> tuple[str, ...]:
    """Where a peer that connects to `connect` listens, so that every other peer of the mesh
    can reach it (two peers that only connect out never meet): a socket of its own in the
    folder of the first Unix socket it connects to, else an ephemeral loopback TCP port."""
    for endpoint in connect:
        if is_unix(endpoint):
            folder = Path(endpoint[len(UNIX_PROTO) + 1:]).parent
            return (unix_endpoint(folder / f"{name}-{os.getpid()}-{os.urandom(3).hex()}.sock"),)
        if endpoint.startswith("tls/"):
            return TLS_LISTEN
    return LOOPBACK_LISTEN


def peer_config(
    listen: Iterable[str] | None = AUTO_LISTEN,
    connect: Iterable[str] = (),
    base_file: str | Path | None = None,
    name: str = "peer",
    tls: str | Path | None = None,
) -> zenoh.Config:
    """A peer configuration: base file (or the defaults of the module docstring) with these
    endpoints.

    `listen` replaces the base's listen endpoints (None keeps the base's; by default,
    without a base file, default_listen(connect, name)); `connect` is added to the base's
    connect endpoints; `tls`: a run's certificate folder (ca.pem, local.pem, local.key), every
    link then mutual TLS with it.
    """
    connect = list(connect)
    if base_file is not None:
        config = zenoh.Config.from_file(str(base_file))
        base_connect = json.loads(config.get_json("connect/endpoints") or "[]")
        if not isinstance(base_connect, list):  # per-mode table: keep the base untouched
            base_connect = []
        if listen == AUTO_LISTEN:
            listen = None
    else:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps("peer"))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("scouting/gossip/enabled", "true")
        base_connect = []
        if listen is None or listen == AUTO_LISTEN:
            listen = default_listen(connect, name)
    if listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    endpoints = list(dict.fromkeys([*base_connect, *connect]))
    if endpoints:
        config.insert_json5("connect/endpoints", json.dumps(endpoints))
    if tls is not None:
        config.insert_json5("transport/link/tls", json.dumps(mutual_tls(tls, LOCAL_ROLE)))
    return config


def mutual_tls(pki_dir: str | Path, role: str) -> dict:
    """The ``transport/link/tls`` section of a session that listens and connects as `role`
    with the certificates of `activeteleop pki` in pki_dir (ca.pem, <role>.pem, <role>.key):
    mutual authentication, the peer's name checked against its certificate."""
    d = Path(pki_dir)
    cert, key = str(d / f"{role}.pem"), str(d / f"{role}.key")
    return {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True,
            "listen_private_key": key, "listen_certificate": cert,
            "connect_private_key": key, "connect_certificate": cert,
            "verify_name_on_connect": True}


@dataclass(frozen=True)
class SessionPlan:
    """How a process joins the bus: its configuration, and whether it is alone on a bus of its
    own (`where`: its listener, or "" when it has none)."""

    config: zenoh.Config
    alone: bool = False
    where: str = ""


def session_plan(env: Mapping[str, str] | None = None, *, attach: bool = False,
                 name: str = "process") -> SessionPlan:
    """The session of a service or tool from the environment (module docstring). attach: a
    tool that joins the running stack by itself. ValueError for a stack named in
    ACTIVETELEOP_ATTACH that does not run (or several running and none named, with attach)."""
    env = os.environ if env is None else env
    if env.get(ENV_ROUTER):
        from activeteleop.services.runtime import host_router

        missing = [n for n in (ENV_ROLE, ENV_PKI) if not env.get(n)]
        if missing:
            raise ValueError(f"{ENV_ROUTER} is set but {' and '.join(missing)} is not")
        return SessionPlan(host_router.config(host_router.client_settings(
            env[ENV_ROLE], env[ENV_PKI], env[ENV_ROUTER])))
    if any(env.get(n) for n in (ENV_CONNECT, ENV_LISTEN, ENV_CONFIG)):
        listen = split_endpoints(env.get(ENV_LISTEN))
        return SessionPlan(peer_config(listen=listen or AUTO_LISTEN,
                                       connect=split_endpoints(env.get(ENV_CONNECT)),
                                       base_file=env.get(ENV_CONFIG) or None, name=name,
                                       tls=env.get(ENV_TLS) or None))
    from activeteleop.services.runtime import run_state

    named = env.get(run_state.ENV_ATTACH) or None
    if attach or named:
        record = run_state.attach(env)
        if record is not None:
            return SessionPlan(attached_config(record, name))
    if attach:      # a tool alone: the caller says "no running stack found"
        return SessionPlan(peer_config(listen=(), name=name), alone=True)
    socket = run_state.alone_socket(name, env)
    listen = [unix_endpoint(socket)] if socket is not None else []
    return SessionPlan(peer_config(listen=listen, name=name), alone=True,
                       where=listen[0] if listen else "")


def config_from_env(env: Mapping[str, str] | None = None, *, attach: bool = False,
                    name: str = "process") -> zenoh.Config:
    """The session configuration of a service (attach: of a tool), session_plan's."""
    return session_plan(env, attach=attach, name=name).config


def attached_config(record: Mapping, name: str = "tool") -> zenoh.Config:
    """The configuration that joins a running stack of its run-state record: a peer of the
    launcher's endpoints (listening beside them: default_listen), or a client of a host's
    router with its role's certificate."""
    router = record.get("router")
    if router:
        from activeteleop.services.runtime import host_router

        return host_router.config(host_router.client_settings(
            router["role"], router["pki"], router["endpoint"]))
    return peer_config(connect=record["endpoints"], name=name, tls=record.get("tls") or None)


def open_session(env: Mapping[str, str] | None = None, *, attach: bool = False
                 ) -> zenoh.Session:
    """zenoh.open(config_from_env(env, attach=attach))."""
    return zenoh.open(config_from_env(env, attach=attach))
