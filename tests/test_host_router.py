"""A host's router and its clients (services/runtime/host_router.py), the stack file's
[zenoh.router] table, and the services' configuration from the launcher's environment. The
real routers in network namespaces are in test_netns_deployment.py."""

from __future__ import annotations

import json
import textwrap

import pytest

from activeteleop.services.runtime import host_router, zenoh_config
from activeteleop.tools import pki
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
