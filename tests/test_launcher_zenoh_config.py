"""The loopback Zenoh peer configuration shared by the launcher and the services."""

from __future__ import annotations

import json
import os
import re

import pytest

from activeteleop.services.runtime import run_state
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


def _running_stack(run_dir) -> dict:
    """A run-state file of a live launcher (this process stands in for it)."""
    record = {"stack": "sim", "pid": os.getpid(), "vehicle": "uav1",
              "endpoints": ["unixsock-stream//nowhere/launcher.sock"]}
    run_state.write(run_dir, record)
    return record


def test_a_service_told_nothing_runs_alone_beside_a_running_stack(tmp_path):
    """Issue 25: a service started by hand never joins a stack by itself; it listens on a
    socket of its own in the run folder and nothing else."""
    _running_stack(tmp_path)
    plan = zc.session_plan({run_state.ENV_RUN_DIR: str(tmp_path)}, name="mavlink-bridge")
    assert plan.alone
    assert plan.where == f"unixsock-stream/{tmp_path}/alone-mavlink-bridge-{os.getpid()}.sock"
    assert get(plan.config, "listen/endpoints") == [plan.where]
    assert get(plan.config, "connect/endpoints") == []


def test_tools_join_the_running_stack_and_services_only_when_it_is_named(tmp_path):
    record = _running_stack(tmp_path)
    env = {run_state.ENV_RUN_DIR: str(tmp_path)}
    for plan in (zc.session_plan(env, attach=True, name="topic"),
                 zc.session_plan({**env, run_state.ENV_ATTACH: "sim"}, name="viz")):
        assert not plan.alone
        assert get(plan.config, "connect/endpoints") == record["endpoints"]
        (listen,) = get(plan.config, "listen/endpoints")     # beside the launcher's socket
        assert re.fullmatch(rf"unixsock-stream//nowhere/(topic|viz)-{os.getpid()}-\w+\.sock",
                            listen)
    with pytest.raises(ValueError, match=r"no running stack 'px4' \(running: sim\)"):
        zc.session_plan({**env, run_state.ENV_ATTACH: "px4"}, name="viz")


def test_a_tool_with_no_stack_to_join_is_alone_without_a_listener(tmp_path):
    plan = zc.session_plan({run_state.ENV_RUN_DIR: str(tmp_path)}, attach=True)
    assert plan.alone and plan.where == "" and get(plan.config, "listen/endpoints") == []


def test_unix_endpoints_are_checked_and_passed_through():
    zc.check_endpoint("unixsock-stream//run/user/7/activeteleop/sim-1.bus/launcher.sock")
    with pytest.raises(ValueError, match="absolute path"):
        zc.check_endpoint("unixsock-stream/relative.sock")
    assert zc.resolve_endpoint("unixsock-stream//a/b.sock") == "unixsock-stream//a/b.sock"
    assert zc.is_plaintext_tcp("tcp/127.0.0.1:7447") and not zc.is_plaintext_tcp("tls/h:1")
    assert not zc.is_plaintext_tcp("unixsock-stream//a/b.sock")
