"""A host's router and its clients (services/runtime/host_router.py), the stack file's
[zenoh.router] table, and the services' configuration from the launcher's environment. The
real routers in network namespaces are in test_netns_deployment.py."""

from __future__ import annotations

import json
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh

from activeteleop.protocol import access
from activeteleop.services.runtime import host_router, zenoh_config
from activeteleop.tools.hosts import pki
from activeteleop.tools.launcher.stack import StackError, parse_stack
from activeteleop.tools.launcher.supervisor import resolved_router


def test_every_listener_of_a_router_is_mutual_tls_and_a_lost_link_shows_in_a_second():
    s = host_router.router_settings("vehicle", "/pki", 7448, link_listen=["tls/0.0.0.0:7447"])
    assert s["listen/endpoints"] == ["tls/127.0.0.1:7448", "tls/0.0.0.0:7447"]
    assert s["transport/link/tls"]["enable_mtls"] is True
    assert s["transport/shared_memory/enabled"] is False
    assert s["scouting/multicast/enabled"] is False and s["scouting/gossip/enabled"] is False
    assert s["transport/link/tx/lease"] < 1000
    assert s["access_control"]["default_permission"] == "deny"
    with pytest.raises(ValueError, match="only tls/ crosses hosts"):
        host_router.router_settings("ground", "/pki", 7448, link_connect=["tcp/10.0.0.2:7447"])


def test_a_service_is_a_client_of_its_router_with_the_hosts_certificate():
    s = host_router.client_settings("ground", "/pki", "tls/127.0.0.1:7448")
    assert s["mode"] == "client" and s["listen/endpoints"] == []
    assert s["connect/endpoints"] == ["tls/127.0.0.1:7448"]
    assert s["transport/link/tls"]["connect_certificate"] == "/pki/ground.pem"
    assert s["transport/shared_memory/enabled"] is False


def test_the_launchers_environment_makes_a_service_a_client(tmp_path):
    env = {zenoh_config.ENV_ROUTER: "tls/127.0.0.1:7448", zenoh_config.ENV_ROLE: "vehicle",
           zenoh_config.ENV_PKI: str(tmp_path)}
    config = zenoh_config.config_from_env(env)
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tls/127.0.0.1:7448"]
    with pytest.raises(ValueError, match="ACTIVETELEOP_ROLE"):
        zenoh_config.config_from_env({zenoh_config.ENV_ROUTER: "tls/127.0.0.1:7448",
                                      zenoh_config.ENV_PKI: str(tmp_path)})


ROUTER_STACK = """
    [zenoh.router]
    role = "vehicle"
    pki = "keys"
    local_port = 0
    link_listen = ["tls/0.0.0.0:7447"]

    [services.uav-sim]
    command = "true"
"""


def test_a_stack_with_a_router(tmp_path):
    stack = parse_stack(textwrap.dedent(ROUTER_STACK), tmp_path / "vehicle.toml")
    r = stack.zenoh.router
    assert r.role == "vehicle" and r.pki == (tmp_path / "keys").resolve()
    assert r.link_listen == ("tls/0.0.0.0:7447",) and r.acl is True
    pki.init(tmp_path / "keys")
    with pytest.raises(FileNotFoundError, match="vehicle.pem, vehicle.key"):
        resolved_router(r, {})
    pki.issue(tmp_path / "keys", "vehicle", ips=["127.0.0.1"])
    resolved = resolved_router(r, {"ACTIVETELEOP_LINK_LISTEN": "tls/10.77.0.2:7447"})
    assert resolved.local_port > 0 and resolved.link_listen == ("tls/10.77.0.2:7447",)


@pytest.mark.parametrize("table, expect", [
    ('pki = "k"', "zenoh.router.role: missing"),
    ('role = "drone"', "zenoh.router.role: must be \"ground\" or \"vehicle\""),
    ('role = "ground"\nlink_connect = ["tcp/10.0.0.2:7447"]', "only tls/ endpoints cross hosts"),
    ('role = "ground"\nlocal_port = 70000', "must be a TCP port"),
    ('role = "ground"\nacl = "yes"', "zenoh.router.acl: must be true or false"),
    ('role = "ground"\nrol = "x"', "zenoh.router.rol: unknown field"),
])
def test_a_bad_router_table_names_the_field(table, expect):
    text = f"[zenoh.router]\n{table}\n\n[services.a]\ncommand = \"true\"\n"
    with pytest.raises(StackError, match=expect.replace("(", r"\(").replace(")", r"\)")):
        parse_stack(text, "bad.toml")


def test_the_router_settings_are_zenohs_own_keys_with_these_values():
    r = host_router.HostRouter("ground", Path("/pki"), 7448, ("tls/0.0.0.0:7447",),
                               ("tls/10.0.0.2:7447",), acl=True)
    s = r.settings()
    assert s == host_router.router_settings("ground", Path("/pki"), 7448,
                                            ("tls/0.0.0.0:7447",), ("tls/10.0.0.2:7447",), True)
    config = host_router.config(s)               # zenoh refuses a key it does not know
    got = {path: json.loads(config.get_json(path)) for path in (
        "mode", "connect/endpoints", "connect/timeout_ms", "connect/exit_on_failure",
        "connect/retry", "transport/link/tx/lease", "transport/link/tx/keep_alive")}
    assert got == {
        "mode": "router", "connect/endpoints": ["tls/10.0.0.2:7447"],
        "connect/timeout_ms": -1, "connect/exit_on_failure": False,
        "connect/retry": {"period_init_ms": 200, "period_max_ms": 1000,
                          "period_increase_factor": 2.0},
        "transport/link/tx/lease": host_router.LEASE_MS,
        "transport/link/tx/keep_alive": host_router.KEEP_ALIVE}
    assert s["transport/link/tls"]["listen_certificate"] == "/pki/ground.pem"
    assert s["access_control"] == access.access_control(local_role="ground")
    assert "access_control" not in host_router.router_settings("ground", "/pki", 7448,
                                                               acl=False)
    assert r.local_endpoint == "tls/127.0.0.1:7448"
    open_door = host_router.HostRouter("ground", Path("/pki"), 7448, acl=False)
    assert "access_control" not in open_door.settings()


class _Inbox:
    def __init__(self) -> None:
        self.got: list[str] = []
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self.lock:
            self.got.append(str(sample.key_expr).split("/", 3)[3])

    def keys(self) -> set[str]:
        with self.lock:
            return set(self.got)


def test_a_hosts_router_gives_its_own_services_everything_and_the_other_host_its_share(
        tmp_path):
    d = tmp_path / "pki"
    pki.init(d)
    for role in ("vehicle", "ground", "vision"):
        pki.issue(d, role, ips=["127.0.0.1"])
    router = host_router.HostRouter("vehicle", d, zenoh_config.free_port())
    r = zenoh.open(host_router.config(router.settings()))
    clients = {name: zenoh.open(host_router.config(host_router.client_settings(
        role, d, router.local_endpoint))) for name, role in (
        ("camera", "vehicle"), ("vision", "vehicle"), ("ground", "ground"))}
    inboxes = {name: _Inbox() for name in ("vision", "ground")}
    subs = [clients[n].declare_subscriber("activeteleop/v1/uav1/**", inboxes[n])
            for n in inboxes]
    try:
        time.sleep(0.5)
        for _ in range(20):
            for topic in ("uav-sim/camera/image", "uav-sim/state"):
                clients["camera"].put(f"activeteleop/v1/uav1/{topic}", b"x")
            time.sleep(0.02)
        time.sleep(0.3)
        # the vehicle's own services get everything its router carries, raw images included
        assert inboxes["vision"].keys() == {"uav-sim/camera/image", "uav-sim/state"}
        # the ground gets its share, not the raw image
        assert inboxes["ground"].keys() == {"uav-sim/state"}
        with pytest.raises(zenoh.ZError):          # no certificate, no session
            zenoh.open(host_router.config({**host_router.client_settings(
                "vehicle", d, router.local_endpoint), "transport/link/tls": {
                    "root_ca_certificate": str(d / "ca.pem")}}))
    finally:
        for sub in subs:
            sub.undeclare()
        for c in clients.values():
            c.close()
        r.close()
