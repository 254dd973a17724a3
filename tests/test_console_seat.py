"""The console's pilot seat (one pilot, handover, dead-man, confirmed actions) and what its
telemetry shows (features as pixels, the cue's state, the chi_tot trend)."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.protocol import codec, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.console.seat import PilotSeat
from activeteleop.services.console.telemetry import (
    TREND_POINTS,
    ConsoleTelemetry,
    project,
    world_to_camera,
)

H = codec.HeaderStamper("test")


def test_the_first_page_flies_and_a_second_one_only_watches():
    seat = PilotSeat()
    assert seat.connect("a") == "pilot"
    assert seat.connect("b") == "viewer"
    assert seat.set_input("a", 0.0, (0.5, 0.0), True, "pointer")
    assert not seat.set_input("b", 0.0, (-1.0, 0.0), True, "pointer")
    assert seat.refused_inputs == 1
    inp = seat.current_input(0.1)
    np.testing.assert_allclose(inp.deflection, [0.5, 0.0])
    assert inp.deadman and inp.pilot == "a" and inp.device == "pointer"


def test_handover_is_explicit_and_a_free_seat_is_taken_on_request():
    seat = PilotSeat()
    seat.connect("a")
    seat.connect("b")
    assert not seat.request_control("b")          # queued: a still flies
    assert seat.pilot == "a" and seat.requests == ["b"]
    assert not seat.hand_over("b", "b")            # only the pilot hands over
    assert not seat.hand_over("a", "c")            # to a page that asked
    assert seat.hand_over("a", "b")
    assert seat.pilot == "b" and seat.role("a") == "viewer"
    assert seat.give_up("b") and seat.pilot is None
    assert seat.request_control("a") and seat.pilot == "a"


@pytest.mark.parametrize("event", ["stale", "released", "hidden", "disconnected"])
def test_the_input_is_zero_when_the_pilot_lets_go_in_any_way(event):
    seat = PilotSeat(input_timeout_s=0.2)
    seat.connect("a")
    seat.set_input("a", 0.0, (0.0, 1.0), True, "keyboard")
    t = 0.1
    if event == "stale":
        t = 0.25
    elif event == "released":
        seat.set_input("a", 0.05, (0.0, 1.0), False, "keyboard")
    elif event == "hidden":
        seat.page_hidden("a")
    else:
        seat.disconnect("a")
    inp = seat.current_input(t)
    assert not inp.deadman and not np.any(inp.deflection) and inp.device == "none"


def test_an_input_off_the_disc_is_full_deflection_and_a_non_finite_one_is_refused():
    seat = PilotSeat()
    seat.connect("a")
    seat.set_input("a", 0.0, (3.0, 4.0), True, "gamepad")
    np.testing.assert_allclose(seat.current_input(0.0).deflection, [0.6, 0.8])
    assert not seat.set_input("a", 0.0, (np.nan, 0.0), True, "gamepad")
    assert not seat.set_input("a", 0.0, (1.0,), True, "gamepad")


def test_an_action_is_sent_only_once_confirmed_by_the_pilot_in_time():
    seat = PilotSeat(confirm_timeout_s=10.0)
    seat.connect("a")
    seat.connect("b")
    assert seat.ask("b", "arm", 0.0) is None
    assert seat.ask("a", "self-destruct", 0.0) is None
    token = seat.ask("a", "arm", 0.0)
    assert seat.confirm("b", token, 1.0) is None   # not the pilot's token
    token = seat.ask("a", "arm", 0.0)
    assert seat.confirm("a", token, 1.0) == "arm"
    assert seat.confirm("a", token, 1.0) is None   # once
    late = seat.ask("a", "land", 0.0)
    assert seat.confirm("a", late, 10.5) is None
    pending = seat.ask("a", "takeoff", 0.0)
    seat.request_control("b")
    assert seat.hand_over("a", "b")
    assert seat.confirm("a", pending, 1.0) is None  # the seat changed hands


def test_pixels_of_bearings_and_of_world_points():
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    np.testing.assert_allclose(project(K, np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 1.0]])),
                               [[160, 120], [190, 60]])
    # a point 1 m east and 2 m north of a camera 10 m above it: right of and above the centre
    pc = world_to_camera(np.array([[1.0, 2.0, 0.0]]), np.array([0.0, 0.0, 10.0]))
    np.testing.assert_allclose(pc, [[1.0, -2.0, 10.0]])


def _telemetry_with_camera() -> ConsoleTelemetry:
    tel = ConsoleTelemetry()
    tel.on_calibration(messages.camera_calibration(H.header(0), 320, 240, 300, 300, 160, 120))
    tel.on_uav(messages.uav_state(H.header(0), [0.0, 0.0, 10.0], [0, 0, 0], 10.0,
                                  hovering=False), 0.0)
    return tel


def test_tracked_features_come_from_the_bearings_and_lost_ones_from_the_map():
    tel = _telemetry_with_camera()
    tel.on_bearings(messages.bearings(H.header(0), [4], [[0.0, 0.0, 1.0]]))
    tel.on_map(messages.feature_map(
        H.header(0), [4, 7, 9], np.array([[0, 0, 0], [1, 1, 0], [100, 0, 0]], float),
        np.tile(np.eye(3), (3, 1, 1)), [True, False, False], [0.1, 0.1, 0.1],
        [1e-4, 1e-4, 1e-4], 0, 0), 0.5)
    features = {f["id"]: f for f in tel.features()}
    assert features[4] == {"id": 4, "u": 160.0, "v": 120.0, "tracked": True}
    assert features[7]["tracked"] is False
    assert features[7]["u"] == pytest.approx(190.0) and features[7]["v"] == pytest.approx(90.0)
    assert 9 not in features                       # out of the image


def test_the_cue_is_applied_only_while_fresh_and_taken_by_the_master():
    tel = _telemetry_with_camera()
    tel.on_force(messages.assistive_force(H.header(0), [0.5, 0.0], [0.0, 0.0], 3), 1.0,
                 now_ns=20_000_000)
    tel.on_master(messages.master_state(H.header(0), *[np.zeros(6)] * 4,
                                        feedback_enabled=True, force_fresh=True), 1.0)
    force = tel.snapshot(1.1)["force"]
    assert force["applied"] and not force["stale"] and force["latency_s"] == 0.02
    assert force["features_in_view"] == 3
    assert tel.snapshot(1.3)["force"]["stale"]
    assert not tel.snapshot(1.3)["force"]["applied"]


def test_the_chi_error_trend_uses_the_truth_where_there_is_one():
    tel = _telemetry_with_camera()
    m = messages.feature_map(H.header(0), [4], np.array([[0.0, 0.0, 0.0]]),
                             np.eye(3)[None], [True], [0.12], [4e-4], 0, 0)
    tel.on_map(m, 0.0)
    assert tel.chi_trend == type(tel.chi_trend)() and tel.sigma_trend[-1][1] == 0.02
    tel.on_truth(messages.feature_truth(H.header(0), [4], [[0.0, 0.0, 0.0]]))
    tel.on_map(m, 0.5)
    assert tel.chi_trend[-1] == (0.5, pytest.approx(0.02))   # |0.12 - 1/10|
    estimation = tel.snapshot(0.6)["estimation"]
    assert estimation["tracked"] == 1 and estimation["lost"] == 0


def test_the_vehicle_panel_shows_the_autopilot_when_there_is_one():
    tel = _telemetry_with_camera()
    assert tel.snapshot(0.0)["vehicle"]["autopilot"] is None
    tel.on_vehicle(pb.VehicleStatus(header=H.header(0), autopilot="px4", connected=True,
                                    armed=True, mode="OFFBOARD", heartbeat_age_s=0.3), 0.0)
    v = tel.snapshot(0.5)["vehicle"]
    assert (v["autopilot"], v["armed"], v["mode"], v["altitude_m"]) == ("px4", True,
                                                                         "OFFBOARD", 10.0)


def test_the_seats_edges_unknown_pages_boundaries_and_counts():
    seat = PilotSeat(input_timeout_s=0.25)
    idle = seat.current_input(0.0)
    assert (idle.pilot, idle.deadman, idle.device) == ("", False, "none")
    np.testing.assert_array_equal(idle.deflection, [0.0, 0.0])
    assert not seat.request_control("ghost") and seat.pilot is None   # not connected
    seat.disconnect("ghost")                                          # nothing to undo
    seat.connect("a")
    assert seat.request_control("a")                                  # already the pilot
    seat.connect("b")
    seat.connect("c")
    assert not seat.hand_over("a", "c")        # connected, but did not ask
    assert not seat.give_up("b") and seat.pilot == "a"
    seat.request_control("b")
    seat.disconnect("b")
    assert seat.requests == [] and seat.clients == ["a", "c"]
    seat.set_input("a", 1.0, (0.3, 0.4), True, "k" * 40)
    held = seat.current_input(1.25)                                    # exactly the time-out
    assert held.deadman and held.device == "k" * 32 and held.pilot == "a"
    assert not seat.current_input(1.2501).deadman
    seat.set_input("c", 1.0, (0.1, 0.0), True, "pointer")
    seat.set_input("c", 1.0, (0.1, 0.0), True, "pointer")
    assert seat.refused_inputs == 2
    seat.disconnect("a")
    assert seat.pilot is None and not seat.current_input(1.1).deadman
    assert seat.request_control("c") and seat.pilot == "c"


def test_a_confirmation_is_valid_until_its_deadline_and_only_for_its_asker():
    seat = PilotSeat(confirm_timeout_s=10.0)
    seat.connect("a")
    seat.connect("b")
    token = seat.ask("a", "land", 0.0)
    assert seat.confirm("a", token, 10.0) == "land"              # exactly at the deadline
    token = seat.ask("a", "arm", 0.0)
    seat.request_control("b")
    seat.hand_over("a", "b")
    assert seat.confirm("b", token, 1.0) is None                 # b flies, but a asked
    other = seat.ask("b", "hold", 0.0)
    assert other is not None and other != token
    seat.disconnect("b")
    seat.request_control("a")
    assert seat.confirm("b", other, 1.0) is None


def test_everything_the_page_shows_from_every_message():
    """Each value of the snapshot, worked out by hand from the messages."""
    tel = _telemetry_with_camera()
    tel.on_uav(messages.uav_state(H.header(0), [1.0, 2.0, 30.0], [0.5, -0.25, 0.0], 32.0,
                                  hovering=False), 10.0)
    tel.on_gps(messages.gps_fix(H.header(0), [1.0, 2.0, 30.0], 3.0 * np.eye(3)), 9.9)
    tel.on_vehicle(pb.VehicleStatus(header=H.header(0), autopilot="px4", connected=True,
                                    armed=True, mode="OFFBOARD", heartbeat_age_s=0.4,
                                    command_fresh=True, event="ok"), 10.25)
    tel.on_force(messages.assistive_force(pb.Header(stamp_ns=1_000_000_000, source="e"),
                                          [0.3, -0.4], [0.0, 0.0], 5), 10.375,
                 now_ns=1_031_250_000)
    tel.on_master(messages.master_state(
        H.header(0), [0.01, -0.02, 0, 0, 0, 0], np.zeros(6), np.zeros(6), np.zeros(6),
        feedback_enabled=True, force_fresh=True, tank_level=0.002, coupling_energy=1e-4,
        tank_available=0.003), 10.4375)
    tel.on_command(messages.velocity_command(H.header(0), [1.5, 0.5]), 10.5)
    tel.on_truth(messages.feature_truth(H.header(0), [3, 8], [[1.0, 2.0, 0.0], [4, -1, 0]]))
    tel.on_bearings(messages.bearings(H.header(0), [3], [[0.0, 0.0, 1.0]]))
    tel.on_map(messages.feature_map(
        H.header(0), [3, 8], np.array([[1.0, 2.0, 0.0], [4.0, -1.0, 0.0]]),
        np.tile(np.eye(3), (2, 1, 1)), [True, False], [0.04, 0.05], [1e-4, 4e-4], 2, 1),
        10.0)
    tel.on_status("vision", messages.service_status(H.header(0), {"a": 2, "b": 3}))
    snapshot = tel.snapshot(10.5)
    assert snapshot["force"] == {"f_a": [0.3, -0.4], "age_s": 0.125, "applied": True,
                                 "stale": False, "feedback_enabled": True,
                                 "latency_s": pytest.approx(0.03125), "features_in_view": 5}
    assert snapshot["command"] == {"v_s": [1.5, 0.5], "speed": pytest.approx(2.5 ** 0.5),
                                   "age_s": 0.0}
    assert snapshot["master"] == {"seen": True, "age_s": 0.0625, "tank": True,
                                  "tank_level": 0.002, "tank_available": 0.003,
                                  "coupling_energy": 1e-4, "stylus": [0.01, -0.02]}
    assert snapshot["vehicle"] == {
        "state_age_s": 0.5, "altitude_m": 30.0, "position_m": [1.0, 2.0],
        "velocity_mps": [0.5, -0.25], "flight": "velocity",
        "gps": {"age_s": pytest.approx(0.6), "sigma_m": pytest.approx(3.0 ** 0.5)},
        "autopilot": "px4", "connected": True, "armed": True, "mode": "OFFBOARD",
        "heartbeat_age_s": pytest.approx(0.4), "command_fresh": True, "event": "ok",
        "status_age_s": 0.25}
    # chi of feature 3: |0.04 - 1/30| over the one tracked feature with a truth
    assert snapshot["estimation"] == {
        "map_age_s": 0.5, "sigma_trend": [(0.0, pytest.approx(0.01))],
        "chi_trend": [(0.0, pytest.approx(0.04 - 1 / 30))], "map_features": 2,
        "tracked": 1, "lost": 1, "reinit_neighbours": 2, "reinit_gps": 1}
    assert snapshot["drops"] == {"vision": 5}
    # feature 8, lost, 3 m east and 3 m south of the camera 30 m above: (190, 150) px
    assert snapshot["features"] == [
        {"id": 3, "u": 160.0, "v": 120.0, "tracked": True},
        {"id": 8, "u": pytest.approx(190.0), "v": pytest.approx(150.0), "tracked": False}]
    assert snapshot["image_size"] == [320, 240]
    tel.on_uav(messages.uav_state(H.header(0), [0, 0, 10], [0, 0, 0], 10.0, hovering=True), 11)
    assert tel.snapshot(11.0)["vehicle"]["flight"] == "hover"


def test_a_page_before_any_message_sees_nothing_yet():
    assert ConsoleTelemetry().snapshot(0.0) == {
        "force": {"f_a": None}, "command": {"v_s": None}, "master": {"seen": False},
        "vehicle": {"state_age_s": None, "autopilot": None},
        "estimation": {"map_age_s": None, "sigma_trend": [], "chi_trend": []},
        "drops": {}, "features": [], "image_size": None}


def test_features_behind_the_camera_outside_the_image_or_tracked_are_not_drawn_as_lost():
    tel = _telemetry_with_camera()                      # camera at (0, 0, 10), 320 x 240
    tel.on_bearings(messages.bearings(H.header(0), [1, 2], [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    ids = [1, 5, 6, 7, 9, 11]
    positions = np.array([[0.0, 0.0, 0.0],      # tracked in this image, lost in the map
                          [0.0, 0.0, 20.0],     # above the camera
                          [-5.34, 0.0, 0.0],    # u = -0.2: just left of the image
                          [-5.33, 0.0, 0.0],    # u = 0.1: the left column
                          [0.0, 4.0, 0.0],      # v = 0: the top row
                          [0.0, -4.0, 0.0]])    # v = 240: just below the image
    tel.on_map(messages.feature_map(H.header(0), ids, positions,
                                    np.tile(np.eye(3), (6, 1, 1)), [False] * 6, [0.1] * 6,
                                    [1e-4] * 6, 0, 0), 0.0)
    drawn = {(f["id"], f["tracked"]) for f in tel.features()}
    assert drawn == {(1, True), (7, False), (9, False)}   # bearing 2 is sideways (z = 0)


def test_no_chi_error_without_a_tracked_feature_of_known_truth():
    tel = _telemetry_with_camera()
    tel.on_truth(messages.feature_truth(H.header(0), [4], [[0.0, 0.0, 0.0]]))
    for tracked, fid in ((False, 4), (True, 5)):
        tel.on_map(messages.feature_map(H.header(0), [fid], np.zeros((1, 3)), np.eye(3)[None],
                                        [tracked], [0.1], [1e-4], 0, 0), 0.0)
    assert len(tel.chi_trend) == 0 and len(tel.sigma_trend) == 2
    two = messages.feature_map(H.header(0), [4, 5], np.zeros((2, 3)),
                               np.tile(np.eye(3), (2, 1, 1)), [True, True], [0.15, 0.5],
                               [1e-4, 1e-4], 0, 0)
    tel.on_truth(messages.feature_truth(H.header(0), [4, 5], [[0.0, 0.0, 0.0], [0, 0, 5.0]]))
    tel.on_map(two, 1.0)
    assert tel.chi_trend[-1] == (1.0, pytest.approx(0.05 + 0.3))     # 1/10 and 1/5


def test_a_pilot_who_gave_the_seat_up_cannot_confirm_what_they_asked_before():
    seat = PilotSeat()
    seat.connect("a")
    token = seat.ask("a", "arm", 0.0)
    seat.give_up("a")
    assert seat.confirm("a", token, 1.0) is None


def test_the_trends_keep_their_last_points_and_need_a_vehicle_for_the_chi_error():
    tel = ConsoleTelemetry()
    tel.on_truth(messages.feature_truth(H.header(0), [4], [[0.0, 0.0, 0.0]]))
    m = messages.feature_map(H.header(0), [4], np.zeros((1, 3)), np.eye(3)[None], [True],
                             [0.1], [1e-4], 0, 0)
    for k in range(TREND_POINTS + 10):
        tel.on_map(m, float(k))
    assert len(tel.chi_trend) == 0                       # a truth, but no vehicle position
    assert len(tel.sigma_trend) == TREND_POINTS and tel.sigma_trend[0][0] == 10.0
    tel.on_uav(messages.uav_state(H.header(0), [0, 0, 10], [0, 0, 0], 10.0, hovering=True), 0)
    for k in range(TREND_POINTS + 10):
        tel.on_map(m, 1000.0 + k)
    assert len(tel.chi_trend) == TREND_POINTS and tel.chi_trend[0][0] == 1010.0


def test_the_cue_state_at_its_time_out_and_without_a_master():
    tel = ConsoleTelemetry(force_timeout_s=0.25)
    tel.on_force(messages.assistive_force(H.header(0), [0.1, 0.0], [0.0, 0.0], 1), 1.0,
                 now_ns=0)
    force = tel.snapshot(1.25)["force"]                   # exactly the time-out: fresh
    assert not force["stale"] and not force["feedback_enabled"] and not force["applied"]
    assert tel.snapshot(1.2501)["force"]["stale"]


def test_the_gps_sigma_and_an_unnamed_autopilot():
    tel = ConsoleTelemetry()
    tel.on_gps(messages.gps_fix(H.header(0), [0.0, 0.0, 0.0], 0.25 * np.eye(3)), 0.0)
    tel.on_vehicle(pb.VehicleStatus(header=H.header(0), autopilot=""), 0.0)
    vehicle = tel.snapshot(0.0)["vehicle"]
    assert vehicle["gps"]["sigma_m"] == 0.5 and vehicle["autopilot"] == "?"


def test_lost_features_on_the_image_border_and_close_below_the_camera():
    tel = ConsoleTelemetry()
    tel.on_calibration(messages.camera_calibration(H.header(0), 320, 240, 300, 300, 160, 120))
    tel.on_uav(messages.uav_state(H.header(0), [0.0, 0.0, 30.0], [0, 0, 0], 30.0,
                                  hovering=True), 0.0)
    positions = np.array([[-16.0, 0.0, 0.0],     # u = 0: the first column, drawn
                          [16.0, 0.0, 0.0],      # u = 320: one past the last, not drawn
                          [0.0, 0.0, 29.5]])     # 0.5 m below the camera, at the centre
    tel.on_map(messages.feature_map(H.header(0), [0, 1, 2], positions,
                                    np.tile(np.eye(3), (3, 1, 1)), [False] * 3, [0.1] * 3,
                                    [1e-4] * 3, 0, 0), 0.0)
    drawn = {f["id"]: (f["u"], f["v"]) for f in tel.features()}
    assert drawn == {0: (0.0, 120.0), 2: (160.0, 120.0)}
