"""The key-expression table."""

from __future__ import annotations

import pytest

from activeteleop.protocol import keys


def test_keys_carry_version_vehicle_service_and_topic():
    k = keys.key("uav1", "estimator", "force")
    assert k == "activeteleop/v1/uav1/estimator/force"
    assert keys.parse(k) == ("uav1", "estimator", "force")
    assert keys.parse(keys.key("uav2", "uav-sim", "camera/image"))[2] == "camera/image"
    assert keys.liveliness_key("uav1", "master") == "activeteleop/v1/uav1/master/alive"
    assert keys.liveliness_key("uav1", "master", "1f2e") == \
        "activeteleop/v1/uav1/master/alive/1f2e"
    assert keys.all_liveliness() == "activeteleop/v1/*/*/alive/**"
    assert keys.all_liveliness("uav1", "master") == "activeteleop/v1/uav1/master/alive/**"
    assert keys.parse_liveliness("activeteleop/v1/uav1/master/alive") == ("uav1", "master", None)
    assert keys.parse_liveliness("activeteleop/v1/uav1/master/alive/1f2e") == \
        ("uav1", "master", "1f2e")
    for bad in ("activeteleop/v1/uav1/master/force", "activeteleop/v1/uav1/master/alive/a/b",
                "activeteleop/v1/uav1/master/alivex"):
        with pytest.raises(ValueError, match="not a liveliness key"):
            keys.parse_liveliness(bad)
    with pytest.raises(ValueError):
        keys.liveliness_key("uav1", "master", "a/b")


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "x$y", "UAV"])
def test_bad_names_are_refused(bad):
    with pytest.raises(ValueError):
        keys.key(bad, "master", "command")


def test_foreign_keys_are_refused():
    with pytest.raises(ValueError, match="not an activeteleop/v1 key"):
        keys.parse("activeteleop/v0/uav1/master/command")
