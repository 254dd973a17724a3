"""The MAVLink bridge's pure parts: modes, commands, setpoints, safety rules, telemetry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.mavlink_bridge import autopilots as ap
from activeteleop.services.mavlink_bridge import telemetry
from activeteleop.services.mavlink_bridge.mavlink import TYPEMASK_VELOCITY_ONLY, mav
from activeteleop.services.mavlink_bridge.node import BridgeConfig, BridgeNode, SourceLock

OFFBOARD = ap.px4_custom_mode(6)
LOITER = ap.px4_custom_mode(4, 3)
POSCTL = ap.px4_custom_mode(3)
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_the_velocity_setpoint_uses_only_the_velocity():
    assert TYPEMASK_VELOCITY_ONLY == 0b0000_1101_1100_0111  # the bits of common.xml
    used = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE | mav.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    assert TYPEMASK_VELOCITY_ONLY & used == 0


def test_mode_tables_come_from_pymavlink():
    assert ap.PX4_MODES == {"OFFBOARD": (6, 0), "AUTO.LOITER": (4, 3), "AUTO.LAND": (4, 6),
                            "AUTO.TAKEOFF": (4, 2), "POSCTL": (3, 0)}  # px4_custom_mode.h
    assert {n: ap.ARDUCOPTER_NUMBERS[n] for n in ("GUIDED", "LOITER", "LAND", "BRAKE")} == \
        {"GUIDED": 4, "LOITER": 5, "LAND": 9, "BRAKE": 17}  # ArduCopter's mode numbers
    assert ap.mode_name(ap.PX4, ap.px4_custom_mode(4, 9)) == "AUTO.SUB9"
    assert ap.mode_name(ap.PX4, ap.px4_custom_mode(12)) == "MAIN12"
    assert ap.mode_name(ap.ARDUPILOT, 99) == "MODE99"
    assert ap.Command(mav.MAV_CMD_NAV_TAKEOFF, (0.0,) * 7).name == "NAV_TAKEOFF"
    assert ap.Command(60000, (0.0,) * 7).name == "60000"


def test_modes_and_commands():
    assert ap.mode_name(ap.PX4, OFFBOARD) == "OFFBOARD"
    assert ap.mode_name(ap.PX4, LOITER) == "AUTO.LOITER"
    assert ap.mode_name(ap.ARDUPILOT, 4) == "GUIDED"
    assert ap.set_mode(ap.PX4, "OFFBOARD").params[:3] == (1.0, 6.0, 0.0)
    assert ap.set_mode(ap.ARDUPILOT, "GUIDED").params[:2] == (1.0, 4.0)
    assert ap.takeoff(ap.PX4, 32.0, 100.0).params[6] == 132.0          # AMSL
    assert ap.takeoff(ap.ARDUPILOT, 32.0, 100.0).params[6] == 32.0     # above home
    assert math.isnan(ap.takeoff(ap.PX4, 32.0, None).params[6])        # PX4's default
    assert ap.message_interval(32, 50.0).params[:2] == (32.0, 20000.0)
    assert ap.land(ap.ARDUPILOT).params[1] == 9.0                      # LAND mode


def _px4(node, t=0.0, mode=POSCTL, armed=True):
    node.on_heartbeat(t, mav.MAV_AUTOPILOT_PX4, ARMED if armed else 1, mode)


def test_setpoint_follows_a_fresh_command_and_stops_on_a_stale_one():
    node = BridgeNode(BridgeConfig(flight_height_m=32.0))
    node.on_local_position(np.array([0.0, 0.0, -32.0]))        # at the flight height
    node.on_master_command(10.0, np.array([1.0, 0.0]))          # east
    assert np.allclose(node.tick(10.1).velocity_ned, [0.0, 1.0, 0.0])   # NED: east is y
    node.on_master_command(10.2, np.array([0.0, 2.0]))          # north
    assert np.allclose(node.tick(10.6).velocity_ned, [2.0, 0.0, 0.0])
    assert np.allclose(node.tick(10.7).velocity_ned, 0.0)       # 0.5 s old: zero, still sent
    node.on_master_command(11.0, np.array([30.0, 40.0]))        # 50 m/s: clamped to 5
    assert np.hypot(*node.tick(11.0).velocity_ned[:2]) == pytest.approx(5.0)


def test_altitude_is_held_at_the_flight_height():
    node = BridgeNode(BridgeConfig(flight_height_m=32.0, altitude_gain_per_s=0.8,
                                   max_climb_mps=1.5))
    assert node.tick(0.0).velocity_ned[2] == 0.0                # no position yet
    node.on_local_position(np.array([0.0, 0.0, -0.3]))          # on the ground
    node.on_master_command(0.0, np.array([1.0, 0.0]))
    assert np.array_equal(node.tick(0.05).velocity_ned, np.zeros(3))   # never lifts off
    node.on_local_position(np.array([0.0, 0.0, -31.0]))         # 1 m low
    assert node.tick(0.1).velocity_ned[2] == pytest.approx(-0.8)   # climb: NED down < 0
    node.on_local_position(np.array([0.0, 0.0, -10.0]))
    assert node.tick(0.2).velocity_ned[2] == pytest.approx(-1.5)   # clamped
    node.on_local_position(np.array([0.0, 0.0, -40.0]))
    assert node.tick(0.3).velocity_ned[2] == pytest.approx(1.5)


def test_the_stream_is_timed_from_the_first_setpoint_sent_to_a_known_vehicle():
    node = BridgeNode()
    for k in range(60):                      # 2 s of ticks before any heartbeat: not sent
        node.tick(k / 30.0)
    assert node.streaming_s(2.0) == 0.0
    _px4(node, 2.0)
    for k in range(15):
        node.tick(2.0 + k / 30.0)
    assert node.streaming_s(2.5) == pytest.approx(0.5)
    assert node.on_operator(2.5, pb.VEHICLE_ACTION_ENGAGE) == []   # 0.5 s of stream only


def test_nothing_is_armed_or_switched_without_an_operator_command():
    node = BridgeNode()
    _px4(node, armed=False)
    commands = [c for k in range(300) for c in node.tick(0.033 * k).commands]
    assert commands == []
    assert node.on_operator(1.0, pb.VEHICLE_ACTION_ARM)[0].command == \
        mav.MAV_CMD_COMPONENT_ARM_DISARM


def test_px4_engage_waits_for_one_second_of_setpoints_then_retries_then_stops():
    node = BridgeNode(BridgeConfig(setpoint_hz=30.0, engage_tries=3, engage_retry_s=1.0))
    _px4(node)
    node.tick(0.0)
    assert node.on_operator(0.1, pb.VEHICLE_ACTION_ENGAGE) == []   # streamed 0.1 s only
    sent = []
    for k in range(4, 200):                                     # up to 6.6 s
        t = k / 30.0
        for c in node.tick(t).commands:
            sent.append((t, c))
    times = [t for t, _ in sent]
    assert times[0] >= 1.0 and all(c.params[1] == 6.0 for _, c in sent)
    assert len(sent) == 3 and np.allclose(np.diff(times), 1.0, atol=0.05)
    assert any("gave up" in e for e in node.take_events())


def test_px4_engage_completes_when_the_heartbeat_shows_offboard_and_is_not_redone():
    node = BridgeNode()
    _px4(node)
    for k in range(40):
        node.tick(k / 30.0)
    (cmd,) = node.on_operator(1.4, pb.VEHICLE_ACTION_ENGAGE)
    assert cmd.command == mav.MAV_CMD_DO_SET_MODE
    _px4(node, 1.5, OFFBOARD)
    assert node.engaged
    _px4(node, 2.0, LOITER)                                     # fell back to hold
    assert not node.engaged
    assert all(not node.tick(2.0 + k / 30.0).commands for k in range(100))
    assert any("not re-engaged" in e for e in node.take_events())


def _engaging_px4() -> BridgeNode:
    """A PX4 vehicle with 1.3 s of setpoints streamed and an ENGAGE just sent."""
    node = BridgeNode()
    _px4(node)
    for k in range(40):
        node.tick(k / 30.0)
    (cmd,) = node.on_operator(1.4, pb.VEHICLE_ACTION_ENGAGE)
    assert cmd.command == mav.MAV_CMD_DO_SET_MODE
    return node


def _commands_after(node: BridgeNode, start: float, ticks: int = 100) -> list:
    return [c for k in range(ticks) for c in node.tick(start + k / 30.0).commands]


@pytest.mark.parametrize("result,name", [(2, "DENIED"), (3, "UNSUPPORTED"), (4, "FAILED")])
def test_a_refused_mode_change_ends_the_engage(result, name):
    """DENIED, UNSUPPORTED and FAILED are final: the bridge does not ask again."""
    node = _engaging_px4()
    node.on_ack(mav.MAV_CMD_DO_SET_MODE, result)
    assert node.last_ack == (mav.MAV_CMD_DO_SET_MODE, name)
    assert _commands_after(node, 1.5) == []
    assert any(f"engage refused ({name})" in e for e in node.take_events())


@pytest.mark.parametrize("result", [0, 1, 5])       # ACCEPTED, TEMPORARILY_REJECTED, IN_PROGRESS
def test_a_mode_change_not_refused_keeps_the_engage_going(result):
    node = _engaging_px4()
    node.on_ack(mav.MAV_CMD_DO_SET_MODE, result)
    retries = _commands_after(node, 1.5, ticks=40)
    assert [c.command for c in retries] == [mav.MAV_CMD_DO_SET_MODE]   # the retry 1 s later


def test_an_ack_of_another_command_does_not_end_the_engage():
    node = _engaging_px4()
    node.on_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 2)
    assert [c.command for c in _commands_after(node, 1.5, ticks=40)] == [mav.MAV_CMD_DO_SET_MODE]


@pytest.mark.parametrize("action", [pb.VEHICLE_ACTION_HOLD, pb.VEHICLE_ACTION_LAND])
def test_hold_or_land_cancels_a_pending_engage(action):
    """The pilot's HOLD or LAND wins over an ENGAGE still being retried: no OFFBOARD request
    follows it."""
    node = _engaging_px4()
    (cmd,) = node.on_operator(1.45, action)
    assert cmd.command != mav.MAV_CMD_DO_SET_MODE or cmd.params[1] != 6.0
    assert _commands_after(node, 1.5, ticks=200) == []


def test_a_pause_in_the_stream_restarts_its_clock():
    """PX4 needs an unbroken stream: a gap of more than three setpoint periods counts the
    stream again from its end, so an ENGAGE after the gap waits another second."""
    node = BridgeNode(BridgeConfig(setpoint_hz=30.0))
    _px4(node)
    for k in range(60):                                         # 2 s unbroken
        node.tick(k / 30.0)
    assert node.streaming_s(59 / 30.0) == pytest.approx(59 / 30.0)
    node.tick(59 / 30.0 + 2.5 / 30.0)                           # a gap of 2.5 periods: kept
    assert node.streaming_s(2.1) > 2.0
    node.tick(3.0)                                              # a gap of about 27 periods
    assert node.streaming_s(3.0) == 0.0
    assert node.on_operator(3.0, pb.VEHICLE_ACTION_ENGAGE) == []
    assert node.streaming_s(3.5) == pytest.approx(0.5)


def test_ardupilot_engage_is_guided_at_once():
    node = BridgeNode()
    node.on_heartbeat(0.0, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, 5)   # LOITER
    (cmd,) = node.on_operator(0.0, pb.VEHICLE_ACTION_ENGAGE)
    assert cmd.params[:2] == (1.0, 4.0)


def test_heartbeat_loss_and_reconnection_are_reported():
    node = BridgeNode(BridgeConfig(heartbeat_timeout_s=3.0))
    _px4(node, 0.0)
    node.tick(2.9)
    assert node.connected
    node.tick(3.2)
    assert not node.connected and node.status(3.2)["heartbeat_age_s"] == pytest.approx(3.2)
    _px4(node, 5.0)
    assert node.connected and node.reconnections == 1
    events = node.take_events()
    assert any("lost" in e for e in events) and any("reconnection 1" in e for e in events)


def test_operator_commands_before_any_heartbeat_are_refused():
    node = BridgeNode()
    assert node.on_operator(0.0, pb.VEHICLE_ACTION_ARM) == []
    assert "no vehicle heartbeat" in node.event


def test_geodetic_projection_round_trip_and_scale():
    origin = telemetry.GeoOrigin(44.6, 10.9, 50.0)
    p = telemetry.geodetic_to_enu(44.6 + 1e-4, 10.9 + 1e-4, 82.0, origin)
    assert p[1] == pytest.approx(11.13, abs=0.01)               # 1e-4 deg of latitude
    assert p[0] == pytest.approx(11.13 * math.cos(math.radians(44.6)), abs=0.01)
    assert p[2] == pytest.approx(32.0)
    o = telemetry.origin_from_pair(44.6 + 1e-4, 10.9 + 1e-4, 82.0, p)
    assert (o.lat_deg, o.lon_deg, o.alt_m) == pytest.approx((44.6, 10.9, 50.0))
    pos, vel = telemetry.local_position_enu(4.0, 3.0, -32.0, 1.0, 0.0, 0.0)
    assert np.array_equal(pos, [3.0, 4.0, 32.0]) and np.array_equal(vel, [0.0, 1.0, 0.0])


# ---- status, operator commands, config ------------------------------------------------------

def test_a_new_bridge_reports_nothing_known():
    status = BridgeNode().status(5.0)
    assert status == dict(
        autopilot="", connected=False, armed=False, mode="", heartbeat_age_s=-1.0,
        command_fresh=False, streaming_s=0.0, last_ack_command=0, last_ack_result="", event="",
        roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, reconnections=0)


def test_the_status_reports_what_the_vehicle_and_the_master_said():
    node = BridgeNode(BridgeConfig(command_timeout_s=0.5))
    _px4(node, 10.0, OFFBOARD, armed=True)
    node.on_attitude(0.1, -0.2, 1.5)
    node.on_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    node.on_master_command(10.2, np.array([1.0, 2.0, 99.0]))   # only the plane is taken
    node.tick(10.0)
    node.tick(10.1)
    status = node.status(10.5)
    assert status["autopilot"] == "px4" and status["connected"] and status["armed"]
    assert status["mode"] == "OFFBOARD"
    assert status["heartbeat_age_s"] == pytest.approx(0.5)
    assert status["command_fresh"] and not node.status(10.7)["command_fresh"]
    assert status["streaming_s"] == pytest.approx(0.5)
    assert (status["last_ack_command"], status["last_ack_result"]) == (
        mav.MAV_CMD_COMPONENT_ARM_DISARM, "ACCEPTED")
    assert status["event"] == "COMMAND_ACK COMPONENT_ARM_DISARM: ACCEPTED"
    assert (status["roll_rad"], status["pitch_rad"], status["yaw_rad"]) == (0.1, -0.2, 1.5)
    node.on_local_position(np.array([0.0, 0.0, -32.0]))
    np.testing.assert_allclose(node.tick(10.6).velocity_ned, [2.0, 1.0, 0.0])


def test_a_long_event_is_cut_to_200_characters_in_the_status():
    node = BridgeNode()
    node.on_ack(9999, 77)                                       # unknown command and result
    assert node.event == "COMMAND_ACK 9999: 77"
    node._say("x" * 300)
    assert node.status(0.0)["event"] == "x" * 200


def test_heartbeats_report_arming_and_mode_changes():
    node = BridgeNode()
    _px4(node, 0.0, POSCTL, armed=False)
    assert node.take_events() == ["vehicle is px4", "mode ? -> POSCTL"]
    assert not node.armed
    _px4(node, 1.0, POSCTL, armed=True)
    assert node.take_events() == ["armed"] and node.armed
    _px4(node, 2.0, LOITER, armed=True)
    assert node.take_events() == ["mode POSCTL -> AUTO.LOITER"]
    _px4(node, 3.0, LOITER, armed=False)
    assert node.take_events() == ["disarmed"] and not node.armed
    node.on_heartbeat(4.0, 99, ARMED, 0)                        # not an autopilot we fly
    assert node.take_events() == [] and node.last_heartbeat == 3.0


def test_reconnections_are_counted():
    node = BridgeNode(BridgeConfig(heartbeat_timeout_s=1.0))
    for k in range(3):
        _px4(node, 10.0 * k)
        node.tick(10.0 * k + 0.99)
        assert node.connected
        node.tick(10.0 * k + 1.01)
        assert not node.connected
    _px4(node, 40.0)
    assert node.reconnections == 3
    lost = [e for e in node.take_events() if e.startswith("vehicle heartbeat lost")]
    assert lost == ["vehicle heartbeat lost (1.0 s)"] * 3


def test_leaving_the_engaged_mode_is_reported_once_and_only_from_it():
    node = BridgeNode()
    _px4(node, 0.0, POSCTL)
    _px4(node, 1.0, LOITER)
    assert not any("not re-engaged" in e for e in node.take_events())
    _px4(node, 2.0, OFFBOARD)
    _px4(node, 3.0, POSCTL)
    assert "left OFFBOARD: not re-engaged (a new ENGAGE is needed)" in node.take_events()


def test_an_engage_pending_when_another_mode_shows_stays_pending():
    node = _engaging_px4()
    _px4(node, 1.5, LOITER)                                     # not the engaged mode
    assert [c.command for c in _commands_after(node, 1.6, ticks=40)] == [mav.MAV_CMD_DO_SET_MODE]


def test_operator_arm_disarm_takeoff_and_land_become_their_commands():
    node = BridgeNode(BridgeConfig(flight_height_m=32.0))
    _px4(node)
    (arm,) = node.on_operator(0.0, pb.VEHICLE_ACTION_ARM)
    (disarm,) = node.on_operator(0.0, pb.VEHICLE_ACTION_DISARM)
    assert arm.command == disarm.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
    assert (arm.params[0], disarm.params[0]) == (1.0, 0.0)
    node.on_global_position(alt_amsl_m=150.0, relative_alt_m=10.0)   # home at 140 m AMSL
    (takeoff,) = node.on_operator(0.0, pb.VEHICLE_ACTION_TAKEOFF, 25.0)
    assert takeoff.command == mav.MAV_CMD_NAV_TAKEOFF and takeoff.params[6] == 165.0
    (default,) = node.on_operator(0.0, pb.VEHICLE_ACTION_TAKEOFF)    # the flight height
    assert default.params[6] == 172.0
    (land,) = node.on_operator(0.0, pb.VEHICLE_ACTION_LAND)
    assert land.command == mav.MAV_CMD_NAV_LAND
    (hold,) = node.on_operator(0.0, pb.VEHICLE_ACTION_HOLD)
    assert hold.params[1:3] == (4.0, 3.0)                            # AUTO.LOITER
    assert node.on_operator(0.0, 99) == []
    events = node.take_events()
    assert events[-1] == "operator: 99" and "operator: TAKEOFF" in events


def test_ardupilot_takeoff_is_above_home_and_land_is_the_land_mode():
    node = BridgeNode()
    node.on_heartbeat(0.0, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, ARMED, 4)
    node.on_global_position(alt_amsl_m=150.0, relative_alt_m=10.0)
    (takeoff,) = node.on_operator(0.0, pb.VEHICLE_ACTION_TAKEOFF, 20.0)
    assert takeoff.params[6] == 20.0
    (land,) = node.on_operator(0.0, pb.VEHICLE_ACTION_LAND)
    assert (land.command, land.params[1]) == (mav.MAV_CMD_DO_SET_MODE, 9.0)


def test_engage_waits_exactly_for_the_stream_time():
    node = BridgeNode(BridgeConfig(setpoint_hz=20.0, offboard_stream_s=1.0))
    _px4(node)
    for k in range(21):                                         # 0.0 .. 1.0 s at 20 Hz
        node.tick(k / 20.0)
    assert node.on_operator(1.0, pb.VEHICLE_ACTION_ENGAGE) != []   # 1.0 s streamed: enough
    node = BridgeNode(BridgeConfig(setpoint_hz=20.0, offboard_stream_s=1.0))
    _px4(node)
    for k in range(20):
        node.tick(k / 20.0)
    assert node.on_operator(0.96, pb.VEHICLE_ACTION_ENGAGE) == []
    assert node.event == "engage: waiting for 1 s of setpoints"


def test_the_stream_survives_a_gap_of_exactly_three_periods():
    node = BridgeNode(BridgeConfig(setpoint_hz=25.0))
    _px4(node)
    node.tick(0.0)
    node.tick(0.12)                                             # 3 periods of 40 ms
    assert node.streaming_s(0.12) == pytest.approx(0.12)
    node.tick(0.26)                                             # 3.5 periods
    assert node.streaming_s(0.26) == 0.0


def test_the_heartbeat_is_lost_only_after_the_timeout():
    node = BridgeNode(BridgeConfig(heartbeat_timeout_s=3.0))
    _px4(node, 100.0)
    node.tick(103.0)
    assert node.connected
    node.tick(103.01)
    assert node.connected is False and node.status(103.01)["connected"] is False


def test_speed_at_the_limit_is_kept_and_a_vehicle_at_the_airborne_height_flies():
    node = BridgeNode(BridgeConfig(max_speed_mps=5.0, airborne_m=1.0, flight_height_m=1.0))
    node.on_local_position(np.array([0.0, 0.0, -1.0]))          # exactly airborne
    node.on_master_command(0.0, np.array([3.0, 4.0]))
    np.testing.assert_allclose(node.tick(0.0).velocity_ned, [4.0, 3.0, 0.0])


@pytest.mark.parametrize("field,value", [
    ("setpoint_hz", 19.9), ("command_timeout_s", 0.0), ("heartbeat_timeout_s", -1.0),
    ("max_speed_mps", 0.0), ("max_climb_mps", 0.0), ("altitude_gain_per_s", 0.0),
    ("engage_retry_s", 0.0), ("ground_link_timeout_s", -0.5)])
def test_bridge_config_names_the_bad_field(field, value):
    with pytest.raises(ValueError, match=f"^{field} must be >=? ?[0-9]+.*got {value}"):
        BridgeConfig(**{field: value})


def test_bridge_config_accepts_20_hz():
    assert BridgeConfig(setpoint_hz=20.0).setpoint_hz == 20.0


def test_a_px4_takeoff_before_any_global_position_leaves_the_altitude_to_px4():
    node = BridgeNode()
    _px4(node)
    (takeoff,) = node.on_operator(0.0, pb.VEHICLE_ACTION_TAKEOFF, 10.0)
    assert math.isnan(takeoff.params[6])


def test_takeoff_above_the_cap_is_refused_with_its_reason():
    node = BridgeNode(BridgeConfig(max_takeoff_altitude_m=50.0))
    node.on_heartbeat(0.0, mav.MAV_AUTOPILOT_PX4, 0, 0)
    assert node.on_operator(0.0, pb.VEHICLE_ACTION_TAKEOFF, 5000.0) == []
    assert node.event == ("TAKEOFF refused: 5000 m is above the cap of 50 m "
                          "(max_takeoff_altitude_m)")
    (takeoff,) = node.on_operator(0.0, pb.VEHICLE_ACTION_TAKEOFF, 50.0)   # at the cap
    assert takeoff.command == mav.MAV_CMD_NAV_TAKEOFF
    with pytest.raises(ValueError, match="flight_height_m 60.0 is above max_takeoff"):
        BridgeConfig(flight_height_m=60.0, max_takeoff_altitude_m=50.0)
    with pytest.raises(ValueError, match="max_takeoff_altitude_m must be > 0"):
        BridgeConfig(flight_height_m=0.0, max_takeoff_altitude_m=0.0)


def test_the_bridge_listens_to_the_first_vehicle_only_and_counts_the_others():
    lock = SourceLock()
    assert not lock.accept((1, 1))                               # nothing before a heartbeat
    assert not lock.accept((255, 190), mav.MAV_AUTOPILOT_INVALID)   # a ground station
    assert lock.accept((1, 1), mav.MAV_AUTOPILOT_PX4)            # the vehicle: locked
    assert lock.accept((1, 1)) and lock.vehicle == (1, 1)
    assert not lock.accept((1, 2))                               # same system, other component
    assert not lock.accept((2, 1), mav.MAV_AUTOPILOT_PX4)        # a second vehicle
    assert not lock.accept((2, 1))
    assert lock.ignored == {(1, 1): 1, (255, 190): 1, (1, 2): 1, (2, 1): 2}
    any_id = SourceLock()                                        # no target: any system id
    assert any_id.accept((7, 1), mav.MAV_AUTOPILOT_ARDUPILOTMEGA) and any_id.vehicle == (7, 1)


def test_a_target_system_is_waited_for():
    lock = SourceLock(target_system=3)
    assert not lock.accept((1, 1), mav.MAV_AUTOPILOT_PX4)
    assert lock.accept((3, 1), mav.MAV_AUTOPILOT_ARDUPILOTMEGA) and lock.vehicle == (3, 1)


def test_a_signing_key_is_64_hex_digits_or_a_passphrase():
    import hashlib

    from activeteleop.services.mavlink_bridge.mavlink import signing_key

    assert signing_key("ab" * 32 + "\n") == bytes.fromhex("ab" * 32)
    assert signing_key(" secret phrase \n") == hashlib.sha256(b"secret phrase").digest()
    with pytest.raises(ValueError, match="empty"):
        signing_key("\n")


def test_a_missing_or_empty_signing_key_file_names_the_field(tmp_path):
    from activeteleop.services.mavlink_bridge.service import BridgeSettings, check_settings

    with pytest.raises(ValueError, match="mavlink-bridge.signing_key_file: .*No such file"):
        check_settings(BridgeSettings(signing_key_file=str(tmp_path / "none.key")))
    (tmp_path / "empty.key").write_text("")
    with pytest.raises(ValueError, match="mavlink-bridge.signing_key_file: .*empty"):
        check_settings(BridgeSettings(signing_key_file=str(tmp_path / "empty.key")))


# ---- the ground link (issue 13: two hosts) ----------------------------------------------

def _linked_px4(timeout_s: float = 1.0) -> BridgeNode:
    """A PX4 vehicle whose bridge needs a fresh ground link, with master commands until
    t = 1.3 s."""
    node = BridgeNode(BridgeConfig(ground_link_timeout_s=timeout_s))
    _px4(node)
    for k in range(40):
        node.on_master_command(k / 30.0, np.zeros(3))
        node.tick(k / 30.0)
    return node


def test_operator_actions_need_a_fresh_ground_link():
    node = BridgeNode(BridgeConfig(ground_link_timeout_s=1.0))
    _px4(node)
    assert node.on_operator(0.5, pb.VEHICLE_ACTION_ARM) == []
    assert "ARM refused: no fresh link to the ground (no master command for ever" in node.event
    node.on_master_command(1.0, np.zeros(3))
    (arm,) = node.on_operator(1.5, pb.VEHICLE_ACTION_ARM)          # 0.5 s after a command
    assert arm.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
    assert node.on_operator(2.1, pb.VEHICLE_ACTION_ARM) == []      # 1.1 s after it
    assert "no master command for 1.1 s" in node.event
    # one host (the default): no link to judge
    one = BridgeNode()
    _px4(one)
    assert one.on_operator(0.5, pb.VEHICLE_ACTION_ARM)


def test_engage_is_refused_with_the_clocks_reason():
    node = _linked_px4()
    assert node.on_operator(1.35, pb.VEHICLE_ACTION_ENGAGE,
                            clock_refusal="the ground's clock offset is unknown") == []
    assert node.event == "ENGAGE refused: the ground's clock offset is unknown"
    (cmd,) = node.on_operator(1.35, pb.VEHICLE_ACTION_ENGAGE, clock_refusal=None)
    assert cmd.command == mav.MAV_CMD_DO_SET_MODE
    # a clock refusal holds back only ENGAGE
    assert node.on_operator(1.36, pb.VEHICLE_ACTION_HOLD, clock_refusal="x")


def test_a_lost_ground_link_holds_an_engaged_vehicle_which_is_not_re_engaged():
    node = _linked_px4()
    node.on_operator(1.35, pb.VEHICLE_ACTION_ENGAGE)
    _px4(node, 1.4, OFFBOARD)
    assert node.engaged
    # the link is lost after t = 1.3 s: HOLD once, 1 s later
    held = [(t, c) for k in range(60) for t in [1.4 + k / 30.0]
            for c in node.tick(t).commands]
    assert len(held) == 1
    t_hold, hold = held[0]
    assert hold.command == mav.MAV_CMD_DO_SET_MODE and 2.3 < t_hold < 2.4
    assert "link to the ground lost" in " ".join(node.take_events())
    _px4(node, 3.5, LOITER)
    # the link comes back: commands flow again, the vehicle stays in hold
    for k in range(60):
        node.on_master_command(3.5 + k / 30.0, np.array([1.0, 0.0, 0.0]))
        assert not node.tick(3.5 + k / 30.0).commands
    assert not node.engaged
    # a new ENGAGE over the fresh link engages again
    assert node.on_operator(5.6, pb.VEHICLE_ACTION_ENGAGE)


def test_an_unengaged_vehicle_is_not_switched_by_a_lost_link():
    node = _linked_px4()
    assert all(not node.tick(1.4 + k / 30.0).commands for k in range(90))


def test_the_ground_link_is_fresh_up_to_its_time_out_and_a_flight_height_at_the_cap_is_allowed():
    node = BridgeNode(BridgeConfig(ground_link_timeout_s=1.0))
    node.on_master_command(1.0, np.zeros(3))
    assert node.ground_link_fresh(2.0) and not node.ground_link_fresh(2.001)
    with pytest.raises(ValueError, match=r"^ground_link_timeout_s must be >= 0, got -0.5$"):
        BridgeConfig(ground_link_timeout_s=-0.5)
    assert BridgeConfig(flight_height_m=50.0, max_takeoff_altitude_m=50.0)


def test_a_vehicle_the_pilot_put_in_offboard_is_held_too_when_the_link_is_lost():
    """Engaged without an ENGAGE (the pilot's own switch to OFFBOARD): the loss still holds."""
    node = _linked_px4()
    _px4(node, 1.35, OFFBOARD)
    held = [c for k in range(60) for c in node.tick(1.4 + k / 30.0).commands]
    assert [c.command for c in held] == [mav.MAV_CMD_DO_SET_MODE]
