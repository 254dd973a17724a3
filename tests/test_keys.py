"""The key-expression table."""

from __future__ import annotations

import pytest

from activeteleop.protocol import keys


def test_keys_carry_version_vehicle_service_and_topic():
    k = keys.key("uav1", "estimator", "force")
    assert k == "activeteleop/v1/uav1/estimator/force"
    assert keys.parse(k) == ("uav1", "estimator", "force")
    assert keys.parse(keys.key("uav2", "uav-sim", "camera/image"))[2] == "camera/image"
    assert keys.key(keys.FLEET, "map", "world") == "activeteleop/v1/fleet/map/world"
    assert keys.liveliness_key("uav1", "master") == "activeteleop/v1/uav1/master/alive"
    assert keys.liveliness_key("uav1", "master", "1f2e") == \
        "activeteleop/v1/uav1/master/alive/1f2e"
    assert keys.all_liveliness() == "activeteleop/v1/*/*/alive/**"
    assert keys.all_liveliness("uav1") == "activeteleop/v1/uav1/*/alive/**"
    assert keys.parse_liveliness("activeteleop/v1/uav1/master/alive") == ("uav1", "master", None)
    assert keys.parse_liveliness("activeteleop/v1/uav1/master/alive/1f2e") == \
        ("uav1", "master", "1f2e")
    for bad in ("activeteleop/v1/uav1/master/force", "activeteleop/v1/uav1/master/alive/a/b",
                "activeteleop/v1/uav1/master/alivex"):
        with pytest.raises(ValueError, match="not a liveliness key"):
            keys.parse_liveliness(bad)
    with pytest.raises(ValueError):
        keys.liveliness_key("uav1", "master", "a/b")


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "x$y", "UAV", "uav1\n"])
def test_bad_names_are_refused(bad):
    with pytest.raises(ValueError):
        keys.key(bad, "master", "command")


def test_foreign_keys_are_refused():
    with pytest.raises(ValueError, match="not an activeteleop/v1 key"):
        keys.parse("activeteleop/v0/uav1/master/command")


def test_control_topics_go_first_unbatched_and_images_last():
    assert keys.qos("master", "command") == keys.Qos("REAL_TIME", express=True, congestion="DROP")
    assert keys.qos("estimator", "force") == keys.CONTROL_QOS
    assert keys.qos("operator", "vehicle-command") == keys.CONTROL_QOS
    assert keys.qos("uav-sim", "camera/image") == keys.Qos("DATA_LOW", False, "DROP")
    assert keys.qos("uav-sim", "state") == keys.Qos("DATA", False, "DROP")
    for service, topic in keys.QOS:
        assert topic in keys.TOPICS[service]


def test_publishers_are_declared_with_their_familys_qos():
    import zenoh

    from activeteleop.services.runtime import zenoh_config
    from activeteleop.services.runtime.zenoh_node import Publisher, qos_options

    session = zenoh.open(zenoh_config.peer_config(listen=zenoh_config.LOOPBACK_LISTEN))
    try:
        command = Publisher(session, keys.key("uav1", "master", "command"), "master")
        image = Publisher(session, keys.key("uav1", "uav-sim", "camera/image"), "uav-sim")
        state = Publisher(session, keys.key("uav1", "uav-sim", "state"), "uav-sim")
        assert command._pub.priority == zenoh.Priority.REAL_TIME
        assert image._pub.priority == zenoh.Priority.DATA_LOW
        assert state._pub.priority == zenoh.Priority.DATA
        for pub in (command, image, state):
            assert pub._pub.congestion_control == zenoh.CongestionControl.DROP
        assert qos_options("someone/else")["priority"] == zenoh.Priority.DATA
        assert qos_options(keys.key("uav2", "estimator", "force"))["express"] is True
    finally:
        session.close()
