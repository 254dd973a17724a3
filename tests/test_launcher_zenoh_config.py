"""The loopback Zenoh peer configuration shared by the launcher and the services."""

from __future__ import annotations

import json

import pytest

from activeteleop.services.runtime import zenoh_config as zc


def get(config, key):
    return json.loads(config.get_json(key))


def test_config_from_env_is_a_loopback_peer_without_multicast():
    config = zc.config_from_env({zc.ENV_CONNECT: "tcp/127.0.0.1:7001, tcp/127.0.0.1:7002"})
    assert get(config, "mode") == "peer"
    assert get(config, "scouting/multicast/enabled") is False
    assert get(config, "scouting/gossip/enabled") is True
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]


def test_listen_from_env_and_a_base_file(tmp_path):
    base = tmp_path / "base.json5"
    base.write_text('{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:7100"] },\n'
                    '  scouting: { multicast: { enabled: false } } }')
    config = zc.config_from_env({zc.ENV_CONFIG: str(base), zc.ENV_LISTEN: "tcp/127.0.0.1:7200",
                                 zc.ENV_CONNECT: "tcp/127.0.0.1:7300"})
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:7200"]
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:7100", "tcp/127.0.0.1:7300"]


def test_endpoints():
    assert zc.split_endpoints(" a, ,b ") == ["a", "b"] and zc.split_endpoints(None) == []
    assert zc.endpoint_host_port("tcp/127.0.0.1:7447") == ("tcp", "127.0.0.1", 7447)
    assert zc.endpoint_host_port("tcp/[::1]:7447") == ("tcp", "::1", 7447)
    for bad in ("127.0.0.1:7447", "tcp/127.0.0.1", "tcp/:80", "tcp/host:port"):
        with pytest.raises(ValueError):
            zc.endpoint_host_port(bad)
    resolved = zc.resolve_endpoint("tcp/127.0.0.1:0")
    proto, host, port = zc.endpoint_host_port(resolved)
    assert (proto, host) == ("tcp", "127.0.0.1") and port > 0
    assert zc.resolve_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"
