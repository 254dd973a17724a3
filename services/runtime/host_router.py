"""The Zenoh configurations of a host of a multi-host deployment (docs/security.md, issue 13):
one router per host, its services its clients, the two routers joined over mutual TLS.

- **The router** (the launcher's own session, `[zenoh] router` in a stack file) listens for
  its services on ``tls/127.0.0.1:<local port>`` and, on the vehicle, for the other router on
  the link address (``link_listen``); the ground's router connects to that (``link_connect``).
  Every listener is mutual TLS with the certificates of `activeteleop pki`: a process without
  a certificate of the deployment's CA cannot join, not even on the host itself, and there is
  no plaintext listener at all. The access control of protocol/access.py runs on the router,
  with this host's role as the local one.
- **The services** are clients of their router with the host's certificate.
- **Both** have multicast and gossip scouting off, shared memory off (it would otherwise carry
  payloads of 3 kB and more past the link and its access control), and a lease of
  ``LEASE_MS`` with ``KEEP_ALIVE`` keep-alives per lease, so that a lost link is noticed in
  under a second (Zenoh's default lease is 10 s).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from activeteleop.protocol import access
from activeteleop.services.runtime.zenoh_config import mutual_tls

LEASE_MS = 600
KEEP_ALIVE = 4
LOCAL_HOST = "127.0.0.1"


def _common(mode: str, pki_dir: str | Path, role: str) -> dict:
    return {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/shared_memory/enabled": False,
        "transport/link/tx/lease": LEASE_MS,
        "transport/link/tx/keep_alive": KEEP_ALIVE,
        "transport/link/tls": mutual_tls(pki_dir, role),
    }


def router_settings(role: str, pki_dir: str | Path, local_port: int,
                    link_listen: Sequence[str] = (), link_connect: Sequence[str] = (),
                    acl: bool = True) -> dict:
    """The host router's configuration as {path: value} (module docstring)."""
    for endpoint in [*link_listen, *link_connect]:
        if not endpoint.startswith("tls/"):
            raise ValueError(f"link endpoint {endpoint!r}: only tls/ crosses hosts")
    s = _common("router", pki_dir, role)
    s["listen/endpoints"] = [f"tls/{LOCAL_HOST}:{local_port}", *link_listen]
    s["connect/endpoints"] = list(link_connect)
    # a router retries its link for ever; it must open before the other host is up
    s["connect/timeout_ms"] = -1
    s["connect/exit_on_failure"] = False
    s["connect/retry"] = {"period_init_ms": 200, "period_max_ms": 1000,
                          "period_increase_factor": 2.0}
    if acl:
        s["access_control"] = access.access_control(local_role=role)
    return s


def client_settings(role: str, pki_dir: str | Path, router: str) -> dict:
    """A service's configuration as {path: value}: a client of its host's router."""
    s = _common("client", pki_dir, role)
    s["connect/endpoints"] = [router]
    s["listen/endpoints"] = []
    return s


def config(settings: dict) -> zenoh.Config:
    """A zenoh.Config of {path: value} settings (insert_json5 of each)."""
    c = zenoh.Config()
    for path, value in settings.items():
        c.insert_json5(path, json.dumps(value))
    return c


@dataclass(frozen=True)
class HostRouter:
    """A host's router as the launcher runs it, its environment overrides applied."""

    role: str
    pki: Path
    local_port: int
    link_listen: tuple[str, ...] = ()
    link_connect: tuple[str, ...] = ()
    acl: bool = True

    @property
    def local_endpoint(self) -> str:
        return f"tls/{LOCAL_HOST}:{self.local_port}"

    def settings(self) -> dict:
        return router_settings(self.role, self.pki, self.local_port, self.link_listen,
                               self.link_connect, self.acl)

    def check_files(self) -> None:
        """FileNotFoundError naming the missing certificate files (`activeteleop pki`)."""
        names = ("ca.pem", f"{self.role}.pem", f"{self.role}.key")
        missing = [n for n in names if not (self.pki / n).is_file()]
        if missing:
            raise FileNotFoundError(
                f"{self.pki}: no {', '.join(missing)} (make them with `activeteleop pki init "
                f"{self.pki}` and `activeteleop pki issue {self.role} --dir {self.pki} --ip ...`)")
