"""Zenoh session configuration for the launcher and for the services it starts.

The loopback scheme (no router, no multicast):

- The launcher opens a Zenoh **peer** session that listens on known endpoints, by default
  ``tcp/127.0.0.1:<port>`` with a free port picked at start (a stack file may fix the port).
- Every service it starts gets ``ACTIVETELEOP_ZENOH_CONNECT=tcp/127.0.0.1:<port>`` (the launcher's
  endpoints) and ``ACTIVETELEOP_ZENOH_LISTEN=tcp/127.0.0.1:0`` (an ephemeral port of its own) in its
  environment. A service builds its session with :func:`config_from_env` (or
  :func:`open_session`): peer mode, multicast scouting off, gossip scouting on.
- Gossip through the launcher tells each peer the others' locators, so the services end up in a
  full mesh on loopback and keep talking to each other even if the launcher's session goes away.

Environment variables read by :func:`config_from_env`:

``ACTIVETELEOP_ZENOH_CONFIG``
    a Zenoh JSON5 configuration file used as the base (multi-host deployments); without it the
    base is the loopback peer configuration above.
``ACTIVETELEOP_ZENOH_CONNECT``
    comma-separated endpoints to connect to (added to the base's).
``ACTIVETELEOP_ZENOH_LISTEN``
    comma-separated endpoints to listen on (replace the base's); default ``tcp/127.0.0.1:0``.

``ACTIVETELEOP_ZENOH_ROUTER``, ``ACTIVETELEOP_ROLE``, ``ACTIVETELEOP_PKI``
    set together by a launcher that is its host's router (runtime/host_router.py): the service
    is a client of that router over mutual TLS with the role's certificate, and the three
    variables above are not used.

A service or tool run by hand without any of them joins the running stack that a launcher
announced in the user's run folder (runtime/run_state.py; ``ACTIVETELEOP_ATTACH=NAME``, the
CLI's ``--stack NAME``, chooses among several), or else opens a valid (if lonely) loopback peer.

This module depends only on the standard library and ``zenoh`` so that services can import it.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Iterable, Mapping
from pathlib import Path

import zenoh

ENV_CONFIG = "ACTIVETELEOP_ZENOH_CONFIG"
ENV_CONNECT = "ACTIVETELEOP_ZENOH_CONNECT"
ENV_LISTEN = "ACTIVETELEOP_ZENOH_LISTEN"
ENV_ROUTER = "ACTIVETELEOP_ZENOH_ROUTER"
ENV_ROLE = "ACTIVETELEOP_ROLE"
ENV_PKI = "ACTIVETELEOP_PKI"
#: Set by the launcher for each service: the vehicle id, the service's name, the stack's name and
#: the output folder (absent when the launcher has none).
ENV_VEHICLE = "ACTIVETELEOP_VEHICLE"
ENV_SERVICE = "ACTIVETELEOP_SERVICE"
ENV_STACK = "ACTIVETELEOP_STACK"
ENV_OUT = "ACTIVETELEOP_OUT"
#: Set by the launcher for each start of a service: a nonce its liveliness token carries
#: (keys.liveliness_key), so a late loss of an earlier instance's token is not the new one's.
ENV_INSTANCE = "ACTIVETELEOP_INSTANCE"

LOOPBACK = "127.0.0.1"
LOOPBACK_LISTEN: tuple[str, ...] = (f"tcp/{LOOPBACK}:0",)


def split_endpoints(text: str | None) -> list[str]:
    """'a, b,,c' -> ['a', 'b', 'c']; None or '' -> []."""
    if not text:
        return []
    return [part.strip() for part in text.split(",") if part.strip()]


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
    proto, host, port = endpoint_host_port(endpoint)
    if port != 0 or proto != "tcp":
        return endpoint
    shown = f"[{host}]" if ":" in host else host
    return f"{proto}/{shown}:{free_port(host)}"


def peer_config(
    listen: Iterable[str] | None = LOOPBACK_LISTEN,
    connect: Iterable[str] = (),
    base_file: str | Path | None = None,
) -> zenoh.Config:
    """A peer configuration: base file (or loopback defaults) with these endpoints.

    `listen` replaces the base's listen endpoints (None keeps the base's); `connect` is added to
    the base's connect endpoints.
    """
    if base_file is not None:
        config = zenoh.Config.from_file(str(base_file))
        base_connect = json.loads(config.get_json("connect/endpoints") or "[]")
        if not isinstance(base_connect, list):  # per-mode table: keep the base untouched
            base_connect = []
    else:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps("peer"))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("scouting/gossip/enabled", "true")
        base_connect = []
        if listen is None:
            listen = LOOPBACK_LISTEN
    if listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    endpoints = list(dict.fromkeys([*base_connect, *connect]))
    if endpoints:
        config.insert_json5("connect/endpoints", json.dumps(endpoints))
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


def config_from_env(env: Mapping[str, str] | None = None) -> zenoh.Config:
    """The session configuration of a service, from the variables the launcher sets."""
    env = os.environ if env is None else env
    if env.get(ENV_ROUTER):
        from activeteleop.services.runtime import host_router

        missing = [name for name in (ENV_ROLE, ENV_PKI) if not env.get(name)]
        if missing:
            raise ValueError(f"{ENV_ROUTER} is set but {' and '.join(missing)} is not")
        return host_router.config(host_router.client_settings(
            env[ENV_ROLE], env[ENV_PKI], env[ENV_ROUTER]))
    if not any(env.get(name) for name in (ENV_CONNECT, ENV_LISTEN, ENV_CONFIG)):
        from activeteleop.services.runtime import run_state

        record = run_state.attach(env)
        if record is not None:
            return attached_config(record)
    listen = split_endpoints(env.get(ENV_LISTEN)) or None
    return peer_config(listen=listen, connect=split_endpoints(env.get(ENV_CONNECT)),
                       base_file=env.get(ENV_CONFIG) or None)


def attached_config(record: Mapping) -> zenoh.Config:
    """The configuration that joins a running stack of its run-state record: a peer of the
    launcher's endpoints, or a client of a host's router with its role's certificate."""
    router = record.get("router")
    if router:
        from activeteleop.services.runtime import host_router

        return host_router.config(host_router.client_settings(
            router["role"], router["pki"], router["endpoint"]))
    return peer_config(listen=LOOPBACK_LISTEN, connect=record["endpoints"])


def open_session(env: Mapping[str, str] | None = None) -> zenoh.Session:
    """zenoh.open(config_from_env(env))."""
    return zenoh.open(config_from_env(env))
