"""The group service (services/fleet/group.py, service.py): the formation's commands, a
vehicle held when its state is stale, the group force from the fresh vehicles only, its
settings, and a real `activeteleop run group` process on loopback."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh
from service_process import Inbox, running_service, stop_and_undeclare

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.codec import HeaderStamper, encode
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.fleet import formation
from activeteleop.services.fleet.group import GroupConfig, GroupNode
from activeteleop.services.fleet.service import GroupSettings, group_config

VEHICLES = ("uav1", "uav2", "uav3")
OFFSETS = tuple(map(tuple, formation.line_abreast(3, 24.0)))


def node_in_formation(t: float = 0.0) -> GroupNode:
    node = GroupNode(GroupConfig(VEHICLES, OFFSETS))
    for v, d in zip(VEHICLES, OFFSETS, strict=True):
        node.on_state(v, t, np.add(d, [10.0, 5.0]))
    return node


def test_in_formation_every_vehicle_flies_the_group_velocity() -> None:
    node = node_in_formation()
    out = node.on_command(0.1, np.array([2.0, -1.0]))
    assert set(out) == set(VEHICLES)
    for v in VEHICLES:
        np.testing.assert_allclose(out[v], [2.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(node.centre(0.1), [10.0, 5.0])


def test_out_of_formation_the_corrections_pull_back_and_sum_to_zero() -> None:
    node = node_in_formation()
    node.on_state("uav2", 0.05, [10.0 + 1.0, 5.0])    # within the correction's limit
    out = node.on_command(0.1, np.array([1.0, 0.0]))
    corrections = np.array([out[v] for v in VEHICLES]) - [1.0, 0.0]
    np.testing.assert_allclose(corrections.sum(axis=0), 0.0, atol=1e-12)
    assert corrections[1, 0] < 0          # uav2, east of its slot, is pulled west


def test_a_vehicle_with_a_stale_state_is_held_and_leaves_the_formation() -> None:
    node = node_in_formation(t=0.0)
    node.on_state("uav1", 1.0, np.add(OFFSETS[0], [10.0, 5.0]))
    node.on_state("uav2", 1.0, np.add(OFFSETS[1], [10.0, 5.0]))
    out = node.on_command(1.2, np.array([1.5, 0.0]))     # uav3's state is 1.2 s old
    np.testing.assert_array_equal(out["uav3"], [0.0, 0.0])
    assert node.held == {"uav3"}
    np.testing.assert_allclose(out["uav1"], [1.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(node.centre(1.2), np.mean(np.add(OFFSETS[:2], [10, 5]), axis=0))
    node.on_state("uav3", 1.25, np.add(OFFSETS[2], [10.0, 5.0]))
    assert node.on_command(1.3, np.array([1.5, 0.0]))["uav3"][0] == pytest.approx(1.5)
    assert node.held == set()


def test_non_finite_inputs_never_become_commands() -> None:
    node = node_in_formation()
    out = node.on_command(0.1, np.array([np.nan, 1.0]))
    assert all(np.all(v == 0) for v in out.values())
    node.on_state("uav1", 0.2, [np.inf, 0.0])
    np.testing.assert_allclose(node.centre(0.2), [10.0, 5.0])
    assert node.on_force("uav1", 0.2, [np.nan, 0.0], 5) is None
    assert node.on_force("uav9", 0.2, [1.0, 0.0], 5) is None
    big = node.on_command(0.3, np.array([100.0, 0.0]))
    assert all(np.linalg.norm(v) <= node.config.max_speed + 1e-12 for v in big.values())


def test_the_group_force_is_orthogonal_to_v_g_and_counts_fresh_vehicles_only() -> None:
    node = node_in_formation()
    node.on_command(0.0, np.array([2.0, 0.0]))
    node.on_force("uav1", 0.0, [0.0, 1.0], 10)
    f = node.on_force("uav2", 0.05, [1.0, 3.0], 30)
    assert abs(f @ node.v_g) < 1e-12
    np.testing.assert_allclose(node.j_bar, (10 * np.array([0, 1]) + 30 * np.array([1, 3])) / 40)
    assert node.in_view == 40
    f_late = node.on_force("uav3", 0.5, [0.0, -2.0], 10)   # the others' are 0.45 s old
    np.testing.assert_allclose(node.j_bar, [0.0, -2.0])
    assert f_late[1] < 0


def test_settings_errors_name_the_field() -> None:
    group_config(GroupSettings())
    for bad, field in ((GroupSettings(line_axis="up"), "group.line_axis"),
                       (GroupSettings(vehicles=("uav1", "fleet")), "group.vehicles"),
                       (GroupSettings(gain=0.0), "group.gain"),
                       (GroupSettings(stiffness=500.0), "dt n (k + k_r) / b"),
                       (GroupSettings(vehicles=("uav1", "uav1")), "listed twice")):
        with pytest.raises(ValueError, match=field.replace("(", r"\(").replace(")", r"\)")
                           .replace("+", r"\+")):
            group_config(bad)


@pytest.mark.slow   # a process of its own: not for mutation testing
def test_the_service_commands_each_vehicle_and_sends_the_group_force(tmp_path) -> None:
    settings = '[group]\nvehicles = ["uav1", "uav2"]\nspacing_m = 20.0\n'
    with running_service(tmp_path, "group", settings) as (proc, session, stderr):
        commands = {v: Inbox(pb.VelocityCommand) for v in ("uav1", "uav2")}
        force, state = Inbox(pb.AssistiveForce), Inbox(pb.UavState)
        subs = [session.declare_subscriber(keys.key(v, "master", "command"), commands[v])
                for v in commands]
        subs += [session.declare_subscriber(keys.key(keys.FLEET, "group", "force"), force),
                 session.declare_subscriber(keys.key(keys.FLEET, "group", "state"), state)]
        pubs = {k: session.declare_publisher(k) for k in (
            keys.key(keys.FLEET, "master", "command"), keys.key("uav1", "uav-sim", "state"),
            keys.key("uav2", "uav-sim", "state"), keys.key("uav1", "estimator", "force"),
            keys.key("uav2", "estimator", "force"))}
        stamper = HeaderStamper("test")

        def put(key: str, msg) -> None:
            pubs[key].put(encode(msg), encoding=zenoh.Encoding(codec.encoding(type(msg))))

        def feed(uav2_alive: bool = True) -> None:
            now = time.time_ns()
            put(keys.key("uav1", "uav-sim", "state"), messages.uav_state(
                stamper.header(now), [0.0, -10.0], [0, 0], 32.0, hovering=False))
            if uav2_alive:
                put(keys.key("uav2", "uav-sim", "state"), messages.uav_state(
                    stamper.header(now), [4.0, 10.0], [0, 0], 32.0, hovering=False))
            put(keys.key(keys.FLEET, "master", "command"),
                messages.velocity_command(stamper.header(now), [1.0, 0.0]))
            put(keys.key("uav1", "estimator", "force"),
                messages.assistive_force(stamper.header(now), [0, 0], [0.0, 0.5], 8))

        try:
            got = commands["uav2"].wait_for(lambda m: np.any(messages.vector(m.v_s_mps)), 12.0,
                                            every=feed)
            assert got is not None, f"no command for uav2; {stderr.read_text()[-2000:]}"
            same = [m for m in commands["uav1"].since(0)
                    if m.header.stamp_ns == got.header.stamp_ns]
            assert same, "no command for uav1 with the same stamp"
            c1, c2 = messages.vector(same[-1].v_s_mps), messages.vector(got.v_s_mps)
            # uav2 is 4 m east of its slot: pulled west, uav1 east, about v_g = (1, 0)
            assert c2[0] < 1.0 < c1[0]
            np.testing.assert_allclose((c1 + c2) / 2, [1.0, 0.0], atol=1e-9)
            f = force.wait_for(lambda m: True, 3.0, every=feed)
            assert f is not None, f"no group force; {stderr.read_text()[-2000:]}"
            f_a = messages.vector(f.f_a_n)
            assert abs(f_a[0]) < 1e-9 and f_a[1] > 0 and f.features_in_view == 8
            centre = state.wait_for(lambda m: True, 3.0, every=feed)
            assert centre is not None
            np.testing.assert_allclose(messages.vector(centre.position_m)[:2], [2.0, 0.0])

            # uav2 goes silent: after the 0.5 s time-out it is held, uav1 flies v_g
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                feed(uav2_alive=False)
                time.sleep(0.02)
            held = commands["uav2"].since(time.monotonic() - 0.2)
            assert held and all(not np.any(messages.vector(m.v_s_mps)) for m in held)
            alone = messages.vector(commands["uav1"].since(0)[-1].v_s_mps)
            np.testing.assert_allclose(alone, [1.0, 0.0], atol=1e-9)
        finally:
            stop_and_undeclare(proc, stderr, *subs, *pubs.values())


def test_the_master_takes_its_force_and_state_from_the_group_when_told() -> None:
    from activeteleop.services.master.service import MasterSettings, check_settings

    check_settings(MasterSettings(force_from="group", state_from="group"))
    with pytest.raises(ValueError, match="master.force_from must be one of estimator, group"):
        check_settings(MasterSettings(force_from="vision"))
    with pytest.raises(ValueError, match="master.state_from"):
        check_settings(MasterSettings(state_from="estimator"))


def test_follow_flies_the_leader_with_v_g_and_keeps_the_others_in_their_slots() -> None:
    node = GroupNode(GroupConfig(VEHICLES, OFFSETS, mode="follow", leader="uav2"))
    for v, d in zip(VEHICLES, OFFSETS, strict=True):
        node.on_state(v, 0.0, np.add(d, [10.0, 5.0]))
    node.on_state("uav2", 0.05, np.add(OFFSETS[1], [11.0, 5.0]))   # the leader 1 m ahead
    out = node.on_command(0.1, np.array([1.0, 0.0]))
    np.testing.assert_array_equal(out["uav2"], [1.0, 0.0])          # no correction
    assert out["uav1"][0] > 1.0 and out["uav3"][0] > 1.0            # catching up with it
    np.testing.assert_allclose(node.centre(0.1), np.add(OFFSETS[1], [11.0, 5.0]))


def test_hold_flies_the_leader_alone_and_its_force_only() -> None:
    node = GroupNode(GroupConfig(VEHICLES, OFFSETS, mode="hold", leader="uav3"))
    for v, d in zip(VEHICLES, OFFSETS, strict=True):
        node.on_state(v, 0.0, np.add(d, [10.0, 5.0]))
    out = node.on_command(0.1, np.array([0.0, 2.0]))
    np.testing.assert_array_equal(out["uav3"], [0.0, 2.0])
    assert not np.any(out["uav1"]) and not np.any(out["uav2"])
    node.on_force("uav1", 0.1, [5.0, 0.0], 20)
    f = node.on_force("uav3", 0.1, [1.0, 1.0], 10)
    np.testing.assert_allclose(node.j_bar, [1.0, 1.0])              # uav1's is not counted
    assert abs(f @ node.v_g) < 1e-12
    with pytest.raises(ValueError, match="GroupConfig.leader 'uav9'"):
        GroupConfig(VEHICLES, OFFSETS, mode="follow", leader="uav9")
    with pytest.raises(ValueError, match="GroupConfig.mode"):
        GroupConfig(VEHICLES, OFFSETS, mode="swarm")
