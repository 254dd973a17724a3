"""Foxglove as an operator station (services/viz/operator_gateway.py): the console's seat, its
two-step vehicle actions, the Teleop panel's dead-man and time-outs, malformed input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from activeteleop.services.viz.operator_gateway import FoxgloveOperator, teleop_deflection

A, B = 1, 2          # two Foxglove clients


def _call(op, client, action, request=None, t=0.0):
    payload = b"" if request is None else json.dumps(request).encode()
    return op.call(client, action, payload, t)


def test_an_action_needs_the_pilots_token_once_within_the_time_out():
    op = FoxgloveOperator()
    first = _call(op, A, "arm")
    assert first.response["status"] == "confirm" and first.action is None
    token = first.response["token"]
    assert first.response["expires_in_s"] == 10.0 and "Arm the motors?" in first.response["text"]
    sent = _call(op, A, "arm", {"confirm": token}, t=9.0)
    assert sent.response["status"] == "sent" and sent.action == "arm"
    replayed = _call(op, A, "arm", {"confirm": token}, t=9.5)
    assert replayed.response["status"] == "refused" and replayed.action is None


def test_an_expired_or_other_actions_token_sends_nothing():
    op = FoxgloveOperator()
    token = _call(op, A, "takeoff").response["token"]
    assert _call(op, A, "takeoff", {"confirm": token}, t=10.5).action is None
    token = _call(op, A, "land", t=11.0).response["token"]
    assert _call(op, A, "arm", {"confirm": token}, t=11.5).action is None


def test_only_the_pilot_acts_until_the_seat_is_given_up():
    op = FoxgloveOperator()
    token = _call(op, A, "arm").response["token"]
    refused = _call(op, B, "arm", {"confirm": token}, t=1.0)
    assert refused.action is None and "only the pilot" in refused.response["text"]
    assert _call(op, B, "hold", t=1.0).response["status"] == "refused"
    assert op.control(B, "take_control", 1.0).response["status"] == "viewer"
    assert op.control(A, "release_control", 2.0).response["status"] == "viewer"
    assert op.control(B, "take_control", 3.0).response["status"] == "pilot"
    assert _call(op, B, "hold", t=3.0).response["status"] == "confirm"


def test_a_silent_pilot_lapses_and_the_seat_can_be_taken():
    op = FoxgloveOperator(idle_release_s=30.0)
    _call(op, A, "arm", t=0.0)
    assert op.control(B, "take_control", 20.0).response["status"] == "viewer"
    assert op.control(B, "take_control", 31.0).response["status"] == "pilot"
    assert op.seat.pilot == "foxglove-2"


@pytest.mark.parametrize("payload", [b"{", b"[1]", b'{"confirm": "7"}', b'{"confirm": true}'])
def test_malformed_requests_are_refused_and_counted(payload):
    op = FoxgloveOperator()
    answer = op.call(A, "arm", payload, 0.0)
    assert answer.response["status"] == "refused" and answer.action is None
    assert op.malformed == 1


def test_teleop_maps_forward_to_north_and_left_to_west():
    assert teleop_deflection({"linear": {"x": 1.0}}).tolist() == [0.0, 1.0]
    assert teleop_deflection({"angular": {"z": 1.0}}).tolist() == [-1.0, 0.0]   # left button
    assert teleop_deflection({"linear": {"y": -0.5}}).tolist() == [0.5, 0.0]
    with pytest.raises(ValueError):
        teleop_deflection({"linear": {"x": float("nan")}})


def _twist(x=0.0, z=0.0) -> bytes:
    return json.dumps({"linear": {"x": x, "y": 0.0, "z": 0.0},
                       "angular": {"x": 0.0, "y": 0.0, "z": z}}).encode()


def test_teleop_input_is_held_only_while_fresh_and_released_with_its_channel():
    op = FoxgloveOperator()
    assert op.advertise(A, 5, "/cmd_vel", "geometry_msgs/Twist", "json", 0.0)
    assert op.teleop(A, 5, _twist(x=2.0, z=2.0), 0.0)         # clipped to the unit disc
    held = op.current_input(0.1)
    assert held.deadman and held.device == "foxglove-teleop"
    assert np.allclose(held.deflection, [-np.sqrt(0.5), np.sqrt(0.5)])
    assert not op.current_input(0.25).deadman                  # 200 ms without a message
    op.teleop(A, 5, _twist(x=1.0), 1.0)
    assert op.current_input(1.05).deadman
    op.unadvertise(A, 5)
    assert not op.current_input(1.06).deadman                  # at once
    assert not op.teleop(A, 5, _twist(x=1.0), 1.1)             # the channel is gone


def test_teleop_of_a_viewer_another_schema_or_garbage_moves_nothing():
    op = FoxgloveOperator()
    op.control(A, "take_control", 0.0)
    assert not op.advertise(B, 1, "/cmd_vel", "geometry_msgs/Twist", "cdr", 0.0)
    assert not op.advertise(B, 2, "/pose", "geometry_msgs/Pose", "json", 0.0)
    assert op.advertise(B, 3, "/cmd_vel", "geometry_msgs/msg/Twist", "json", 0.0)
    assert not op.teleop(B, 3, _twist(x=1.0), 0.0)              # B is a viewer
    assert op.seat.refused_inputs == 1
    assert op.advertise(A, 4, "/cmd_vel", "geometry_msgs/Twist", "json", 0.0)
    assert not op.teleop(A, 4, b"not json", 0.1)
    assert not op.teleop(A, 4, b'{"linear": 3}', 0.1)
    assert op.malformed == 2 and not op.current_input(0.1).deadman
