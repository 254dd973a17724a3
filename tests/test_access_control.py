"""The role table (protocol/access.py) and the access control it generates, enforced by a real
Zenoh router (zenoh-python 1.10.2 in router mode) over mutual TLS on loopback: every client
connects with a certificate of tools/hosts/pki.py, and the router lets through only what the
client's role may put and read."""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from activeteleop.protocol import access, keys
from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.hosts import pki

V = "uav1"


def test_the_table_covers_every_published_topic_once():
    owned = [s for s in keys.TOPICS if s in access.SERVICE_ROLE]
    assert sorted(owned) == sorted(keys.TOPICS)          # every publisher has a host
    ground, vehicle = set(access.puts("ground")), set(access.puts("vehicle"))
    assert not ground & vehicle
    assert "activeteleop/v1/*/master/command" in ground
    assert "activeteleop/v1/*/operator/vehicle-command" in ground
    assert "activeteleop/v1/*/map/world" in ground       # the fleet's map, from the ground
    assert "activeteleop/v1/*/estimator/map" in access.reads("ground")
    assert "activeteleop/v1/*/uav-sim/camera/image" in vehicle
    assert "activeteleop/v1/*/uav-sim/camera/image" not in access.reads("ground")
    assert set(access.reads("vehicle")) >= {"activeteleop/v1/*/master/command",
                                            "activeteleop/v1/*/operator/vehicle-command"}
    with pytest.raises(ValueError, match="unknown role 'vision'"):
        access.puts("vision")


def _config(mode: str, pki_dir, role: str, listen=(), connect=(), acl=None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("transport/link/tls", json.dumps(zenoh_config.mutual_tls(pki_dir, role)))
    if acl is not None:
        c.insert_json5("access_control", json.dumps(acl))
    return c


class Inbox:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: dict[str, list[bytes]] = {}

    def __call__(self, sample) -> None:
        with self.lock:
            self.got.setdefault(str(sample.key_expr), []).append(sample.payload.to_bytes())

    def of(self, service: str, topic: str) -> list[bytes]:
        with self.lock:
            return list(self.got.get(keys.key(V, service, topic), []))


@pytest.fixture
def router(tmp_path):
    """(pki folder, endpoint): a router enforcing access.access_control() over mutual TLS."""
    d = tmp_path / "pki"
    pki.init(d)
    for role in ("router", "ground", "vehicle", "vision"):
        pki.issue(d, role, ips=["127.0.0.1"])
    endpoint = f"tls/127.0.0.1:{zenoh_config.free_port()}"
    r = zenoh.open(_config("router", d, "router", listen=[endpoint],
                           acl=access.access_control()))
    try:
        yield d, endpoint
    finally:
        r.close()


def _put_for(session: zenoh.Session, role: str, pairs, seconds: float = 1.5) -> None:
    """Put each (service, topic) every 50 ms for `seconds`, the payload naming the sender."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for service, topic in pairs:
            session.put(keys.key(V, service, topic), role.encode())
        time.sleep(0.05)


def _senders(inbox: Inbox, service: str, topic: str) -> set[bytes]:
    return set(inbox.of(service, topic))


def test_each_role_puts_and_reads_only_its_own_and_a_rogue_role_nothing(router):
    d, endpoint = router
    sessions = {role: zenoh.open(_config("client", d, role, connect=[endpoint]))
                for role in ("ground", "vehicle", "vision")}
    inboxes = {role: Inbox() for role in sessions}
    probed = [("master", "command"), ("operator", "vehicle-command"), ("estimator", "force"),
              ("uav-sim", "state"), ("uav-sim", "camera/image")]
    # exact keys: a wildcard subscription is refused whole unless the role may read all of it
    subs = [sessions[role].declare_subscriber(keys.key(V, service, topic), inboxes[role])
            for role in sessions for service, topic in probed]
    try:
        time.sleep(0.5)
        _put_for(sessions["ground"], "ground", [("master", "command"), ("estimator", "force")])
        _put_for(sessions["vehicle"], "vehicle", [("uav-sim", "state"),
                                                  ("uav-sim", "camera/image"),
                                                  ("estimator", "force")], 1.0)
        _put_for(sessions["vision"], "vision", [("master", "command"),
                                                ("operator", "vehicle-command")], 1.0)
        time.sleep(0.3)
        ground, vehicle, vision = inboxes["ground"], inboxes["vehicle"], inboxes["vision"]
        # the authorised path (a session also hears its own puts, locally)
        assert _senders(vehicle, "master", "command") == {b"ground"}
        assert _senders(ground, "uav-sim", "state") == {b"vehicle"}
        assert _senders(ground, "estimator", "force") == {b"ground", b"vehicle"}
        # the ground cannot spoof the estimator to the vehicle, nor read raw images
        assert _senders(vehicle, "estimator", "force") == {b"vehicle"}
        assert _senders(ground, "uav-sim", "camera/image") == set()
        # a valid certificate of another role commands nothing and reads nothing
        assert _senders(vehicle, "operator", "vehicle-command") == set()
        assert {p for payloads in vision.got.values() for p in payloads} == {b"vision"}
    finally:
        for sub in subs:
            sub.undeclare()
        for s in sessions.values():
            s.close()


def test_a_host_serves_its_own_services_settings_and_either_host_may_ask(router):
    """The live settings (runtime/live_settings.py) through the router: the ground reads the
    vehicle's estimator settings; a ground client cannot answer for the estimator."""
    from activeteleop.services.runtime import live_settings

    d, endpoint = router
    vehicle = zenoh.open(_config("client", d, "vehicle", connect=[endpoint]))
    ground = zenoh.open(_config("client", d, "ground", connect=[endpoint]))
    key = keys.key(V, "estimator", keys.SETTINGS_TOPIC)
    served = [live_settings.serve(vehicle, key, {"k_a": 1.5, "by": "vehicle"}),
              live_settings.serve(ground, key, {"k_a": 99.0, "by": "ground"}),
              live_settings.serve(ground, keys.key(V, "master", keys.SETTINGS_TOPIC),
                                  {"velocity_scale": 2.0})]
    try:
        time.sleep(0.5)
        vehicle_sees = live_settings.ask(vehicle, timeout_s=2.0)
        assert vehicle_sees[(V, "master", "")] == {"velocity_scale": 2.0}

        def answers(session) -> list[str]:
            return sorted(json.loads(r.ok.payload.to_bytes())["settings"]["by"]
                          for r in session.get(key, timeout=2.0) if r.ok is not None)

        assert answers(vehicle) == ["vehicle"]            # the spoofed estimator never routed
        assert "vehicle" in answers(ground)               # the real one answers the ground
    finally:
        for q in served:
            q.undeclare()
        vehicle.close()
        ground.close()


def test_ground_forces_do_not_reach_a_ground_reader(router):
    """A ground client putting estimator/force (spoofing the estimator) reaches nobody: the
    router drops it at ingress, so the master would never see it."""
    d, endpoint = router
    spoofer = zenoh.open(_config("client", d, "ground", connect=[endpoint]))
    master = zenoh.open(_config("client", d, "ground", connect=[endpoint]))
    inbox = Inbox()
    sub = master.declare_subscriber(keys.key(V, "estimator", "force"), inbox)
    try:
        time.sleep(0.5)
        _put_for(spoofer, "ground", [("estimator", "force")], 1.0)
        time.sleep(0.3)
        assert not inbox.of("estimator", "force")
    finally:
        sub.undeclare()
        spoofer.close()
        master.close()


def _grants(section: dict, role: str) -> dict[str, dict]:
    return {r["id"].removeprefix(f"{role}-"): r for r in section["rules"]
            if r["id"].startswith(f"{role}-")}


def test_a_hosts_router_lets_its_own_role_receive_everything_and_puts_only_its_own():
    section = access.access_control(local_role="vehicle")
    vehicle, ground = _grants(section, "vehicle"), _grants(section, "ground")
    everything = ["activeteleop/**"]
    assert vehicle["puts-out"]["key_exprs"] == everything
    assert vehicle["liveliness-out"]["key_exprs"] == everything
    assert vehicle["puts-in"]["key_exprs"] == access.puts("vehicle")
    assert ground["puts-out"]["key_exprs"] == access.reads("ground")
    assert ground["liveliness-out"]["key_exprs"] == access.liveliness("vehicle")
    assert ground["liveliness-in"]["key_exprs"] == access.liveliness("ground")
    for grants in (vehicle, ground):
        assert grants["subscriptions"]["key_exprs"] == everything
        assert grants["subscriptions"]["flows"] == ["ingress", "egress"]
        assert grants["liveliness-query"]["key_exprs"] == everything
        assert grants["replies-out"]["key_exprs"] == everything
        assert grants["clock-ask"]["key_exprs"] == ["activeteleop/v1/hosts/*/clock"]
        assert grants["clock-serve-out"]["key_exprs"] == ["activeteleop/v1/hosts/*/clock"]
    assert vehicle["clock-serve-in"]["key_exprs"] == ["activeteleop/v1/hosts/vehicle/clock"]
    assert ground["replies-in"]["key_exprs"] == (access.liveliness("ground")
                                                + ["activeteleop/v1/hosts/ground/clock"]
                                                + access.settings_keys("ground"))
    assert "activeteleop/v1/*/estimator/settings" in vehicle["settings-serve-in"]["key_exprs"]
    assert "activeteleop/v1/*/estimator/settings" not in ground["settings-serve-in"][
        "key_exprs"]
    policies = {p["id"]: p for p in section["policies"]}
    assert policies["vehicle-policy"]["rules"] == [f"vehicle-{g}" for g in vehicle]
    assert policies["vehicle-policy"]["subjects"] == ["vehicle"]
    # without a local role (one router for both, as in the tests above) neither gets all
    plain = _grants(access.access_control(), "vehicle")
    assert plain["puts-out"]["key_exprs"] == access.reads("vehicle")


def test_status_and_liveliness_keys_name_each_service():
    assert "activeteleop/v1/*/uav-sim/alive/**" in access.liveliness("vehicle")
    assert "activeteleop/v1/*/master/alive/**" in access.liveliness("ground")
    assert "activeteleop/v1/*/estimator/status" in access.puts("vehicle")
    assert "activeteleop/v1/*/estimator/status" in access.reads("ground")
    assert "activeteleop/v1/*/master/status" in access.reads("vehicle")
    for fn in (access.reads, access.services_of):
        with pytest.raises(ValueError, match=r"^unknown role 'vision' \(roles: ground, "
                                             r"vehicle\)$"):
            fn("vision")
