"""The MAVLink vehicle emulator: the pure vehicle model and the real process over UDP."""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from activeteleop.services.mavlink_bridge.mavlink import (
    TYPEMASK_POSITION_ONLY,
    TYPEMASK_VELOCITY_ONLY,
    mav,
    mavutil,
)
from activeteleop.tools.mavlink_emulator import flavours as fl
from activeteleop.tools.mavlink_emulator.process import EmulatorProcess
from activeteleop.tools.mavlink_emulator.vehicle import (
    Home,
    Result,
    Vehicle,
    VehicleConfig,
    ned_to_global,
)

A = Result.ACCEPTED
PX4_OFFBOARD = fl.px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD)
PX4_LOITER = fl.px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_AUTO,
                                mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER)
PX4_MANUAL = fl.px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_MANUAL)


# --- helpers for the pure model ---------------------------------------------------------------
def _vel(v: Vehicle, t: float, vx: float = 0.0, vy: float = 0.0, vz: float = 0.0) -> bool:
    return v.setpoint(t, mav.MAV_FRAME_LOCAL_NED, TYPEMASK_VELOCITY_ONLY, (0.0, 0.0, 0.0),
                      (vx, vy, vz))


def _stream(v: Vehicle, t0: float, t1: float, hz: float = 20.0, **vel: float) -> float:
    """Velocity setpoints at ``hz`` from t0 to t1 (inclusive of t0); returns the last time."""
    t = t0
    n = 0
    while t <= t1 + 1e-9:
        _vel(v, t, **vel)
        n += 1
        t = t0 + n / hz
    return t0 + (n - 1) / hz


def _px4_offboard_hover(alt: float = 5.0) -> tuple[Vehicle, float]:
    """A PX4 vehicle armed in OFFBOARD hovering at ``alt`` m; returns it and the time."""
    v = Vehicle(fl.PX4)
    t = _stream(v, 0.0, 0.5)
    assert v.set_mode(t, PX4_OFFBOARD) is A
    assert v.arm_disarm(t, True) is A
    for n in range(1, 241):  # 12 s of a position setpoint at 20 Hz: climb and settle
        v.setpoint(t + n * 0.05, mav.MAV_FRAME_LOCAL_NED, TYPEMASK_POSITION_ONLY, (0.0, 0.0, -alt),
                   (0.0, 0.0, 0.0))
    t += 240 * 0.05
    assert math.dist(v.position, (0.0, 0.0, -alt)) < 0.02
    _vel(v, t)
    return v, t


def _ardupilot_airborne(alt: float = 5.0, **config: float) -> tuple[Vehicle, float]:
    v = Vehicle(fl.ARDUPILOT, config=VehicleConfig(**config))
    assert v.set_mode(0.0, mav.COPTER_MODE_GUIDED) is A
    assert v.arm_disarm(0.0, True) is A
    assert v.takeoff(0.1, alt) is A
    t = 0.1
    while v.landed_state != mav.MAV_LANDED_STATE_IN_AIR and t < 20.0:
        t += 0.1
        v.advance(t)
    assert v.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    return v, t


# --- numbers and encodings --------------------------------------------------------------------
def test_the_numbers_on_the_wire_are_those_of_common_xml_and_px4() -> None:
    assert TYPEMASK_VELOCITY_ONLY == 3527  # position, acceleration, yaw, yaw rate ignored
    # PX4 main / sub modes as pymavlink spells them
    for name, (main, sub) in {"MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0),
                              "AUTO.TAKEOFF": (4, 2), "AUTO.LOITER": (4, 3),
                              "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6), "ACRO": (5, 0),
                              "OFFBOARD": (6, 0), "STABILIZED": (7, 0)}.items():
        mode = fl.PX4.mode(name)
        assert fl.px4_decode(mode.custom_mode) == (main, sub)
        short = name.removeprefix("AUTO.")
        assert mavutil.px4_map[short][1:] == (main, sub)
        assert mavutil.interpret_px4_mode(0, mode.custom_mode) == short
    # ArduCopter mode numbers
    for mode in fl.ARDUPILOT.modes:
        assert mavutil.mode_mapping_acm[mode.custom_mode] == mode.name
        assert getattr(mav, f"COPTER_MODE_{mode.name}") == mode.custom_mode


def test_px4_custom_mode_round_trip() -> None:
    for main in range(256):
        for sub in (0, 1, 3, 6, 255):
            cm = fl.px4_custom_mode(main, sub)
            assert fl.px4_decode(cm) == (main, sub)
            assert cm & 0xFFFF == 0
    assert PX4_OFFBOARD == 6 << 16 == 393216
    assert PX4_LOITER == (4 << 16) | (3 << 24) == 50593792
    with pytest.raises(ValueError):
        fl.px4_custom_mode(256)
    # DO_SET_MODE params: PX4 param2 main, param3 sub (ignored outside AUTO); ArduPilot param2
    assert fl.PX4.custom_mode_from_command(1, 4, 3) == PX4_LOITER
    assert fl.PX4.custom_mode_from_command(1, 6, 9) == PX4_OFFBOARD
    assert fl.PX4.custom_mode_from_command(1, math.nan, 0) is None
    assert fl.PX4.normalise_custom_mode(PX4_OFFBOARD | (5 << 24)) == PX4_OFFBOARD
    assert fl.ARDUPILOT.custom_mode_from_command(1, 4, 0) == mav.COPTER_MODE_GUIDED


def test_ned_to_global_flat_earth() -> None:
    home = Home(44.6, 10.9, 50.0)
    lat, lon, alt = ned_to_global(home, 1000.0, 1000.0, -20.0)
    assert lat - 44.6 == pytest.approx(math.degrees(1000.0 / 6_378_137.0))
    assert (lon - 10.9) * math.cos(math.radians(44.6)) == pytest.approx(lat - 44.6)
    assert alt == 70.0


# --- PX4 rules ----------------------------------------------------------------------------------
def test_px4_offboard_refused_without_stream_accepted_with_one() -> None:
    v = Vehicle(fl.PX4)
    assert v.mode.name == "AUTO.LOITER" and not v.armed
    assert v.set_mode(1.0, PX4_OFFBOARD) is Result.TEMPORARILY_REJECTED
    _vel(v, 1.1)  # one setpoint is not a stream
    assert v.set_mode(1.2, PX4_OFFBOARD) is Result.TEMPORARILY_REJECTED
    assert any("rejected" in m.text for m in v.drain_messages())
    last = _stream(v, 1.3, 1.6, hz=10.0)
    assert v.set_mode(last + 0.6, PX4_OFFBOARD) is Result.TEMPORARILY_REJECTED  # stale stream
    last = _stream(v, 3.0, 3.3, hz=5.0)  # 2 Hz or more for a moment
    assert v.set_mode(last + 0.1, PX4_OFFBOARD) is A
    assert v.custom_mode == PX4_OFFBOARD


def test_px4_offboard_loss_falls_back_to_loiter_after_half_a_second() -> None:
    v, t = _px4_offboard_hover()
    assert v.mode.name == "OFFBOARD" and v.armed and not v.landed
    v.drain_messages()
    last = _stream(v, t, t + 1.0, vx=1.0)
    v.advance(last + 0.45)
    assert v.mode.name == "OFFBOARD"
    v.advance(last + 0.55)
    assert v.mode.name == "AUTO.LOITER" and v.custom_mode == PX4_LOITER
    texts = [m.text for m in v.drain_messages()]
    assert any("Failsafe" in s for s in texts) and "Mode AUTO.LOITER" in texts
    # hold: it stops near where it was and stays in the air
    v.advance(last + 5.0)
    x0 = v.position[0]
    v.advance(last + 8.0)
    assert abs(v.position[0] - x0) < 0.05 and max(abs(c) for c in v.velocity) < 0.05
    assert v.position[2] == pytest.approx(-5.0, abs=0.3) and v.armed


def test_px4_setpoints_count_in_any_mode_but_fly_only_in_offboard() -> None:
    v = Vehicle(fl.PX4)
    assert v.arm_disarm(0.0, True) is A  # AUTO.LOITER allows arming
    assert not _vel(v, 0.1, vz=-1.0)
    last = _stream(v, 0.2, 1.0, vz=-1.0)
    assert v.landed and v.position == (0.0, 0.0, 0.0)  # not flown in LOITER
    assert v.stream_present(last)
    assert v.set_mode(last, PX4_OFFBOARD) is A
    _stream(v, last + 0.05, last + 1.0, vz=-1.0)
    assert not v.landed and v.position[2] < -0.3  # OFFBOARD lifts off from the ground


def test_px4_arming_rules() -> None:
    v = Vehicle(fl.PX4)
    for name in ("MANUAL", "STABILIZED", "ACRO", "AUTO.LAND", "AUTO.RTL"):
        assert v.set_mode(0.0, fl.PX4.mode(name).custom_mode) is A
        assert v.arm_disarm(0.0, True) is Result.DENIED, name
    for name in ("POSCTL", "ALTCTL", "AUTO.LOITER"):
        assert v.set_mode(0.0, fl.PX4.mode(name).custom_mode) is A
        assert v.arm_disarm(0.0, True) is A and v.armed, name
        assert v.arm_disarm(0.0, False) is A and not v.armed
    assert v.set_mode(0.0, PX4_MANUAL) is A
    assert v.arm_disarm(0.0, True, fl.FORCE_ARM_MAGIC) is A  # the force magic skips the rule
    assert v.arm_disarm(0.0, False) is A
    # OFFBOARD: arming needs the stream too
    last = _stream(v, 1.0, 1.5)
    assert v.set_mode(last, PX4_OFFBOARD) is A
    assert v.arm_disarm(last + 0.1, True) is A
    assert v.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert v.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert v.system_status == 4  # MAV_STATE_ACTIVE
    assert v.set_mode(last + 0.2, 0x7F << 16) is Result.DENIED  # a mode PX4 does not have


def test_px4_disarm_in_the_air_needs_the_force_magic() -> None:
    v, t = _px4_offboard_hover(3.0)
    assert v.arm_disarm(t, False) is Result.DENIED and v.armed
    assert v.arm_disarm(t, False, fl.FORCE_DISARM_MAGIC) is A
    assert not v.armed and v.landed and v.position[2] == 0.0
    assert v.system_status == 3  # MAV_STATE_STANDBY
    assert not v.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED


def test_px4_takeoff_reaches_altitude_then_loiter() -> None:
    v = Vehicle(fl.PX4, home=Home(alt_m=50.0))
    assert v.arm_disarm(0.0, True) is A
    assert v.takeoff(0.0, 55.0) is A  # param7 is AMSL for PX4: 5 m above home
    assert v.mode.name == "AUTO.TAKEOFF"
    t = 0.0
    while v.mode.name == "AUTO.TAKEOFF" and t < 15.0:
        t += 0.1
        v.advance(t)
    assert v.mode.name == "AUTO.LOITER"
    assert 3.0 < t < 8.0  # ~1.5 m/s climb
    v.advance(t + 5.0)
    assert v.position[2] == pytest.approx(-5.0, abs=0.1)
    # NaN altitude (or one below home + 2.5 m): PX4's minimum takeoff altitude
    w = Vehicle(fl.PX4)
    assert w.arm_disarm(0.0, True) is A and w.takeoff(0.0, math.nan) is A
    w.advance(15.0)
    assert w.mode.name == "AUTO.LOITER"
    assert w.position[2] == pytest.approx(-fl.PX4_MIS_TAKEOFF_ALT, abs=0.1)


def test_land_touches_down_and_disarms() -> None:
    v, t = _px4_offboard_hover(2.0)
    assert v.land(t) is A and v.mode.name == "AUTO.LAND"
    v.advance(t + 2.0 / fl.PX4_LAND_SPEED + 1.0)
    assert v.landed and v.armed  # touched down, disarms 2 s later
    v.advance(t + 2.0 / fl.PX4_LAND_SPEED + 4.0)
    assert not v.armed and v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND


# --- ArduPilot rules ---------------------------------------------------------------------------
def test_ardupilot_arming_and_takeoff_rules() -> None:
    v = Vehicle(fl.ARDUPILOT)
    assert v.mode.name == "STABILIZE" and v.custom_mode == 0
    for mode in (mav.COPTER_MODE_RTL, mav.COPTER_MODE_LAND, mav.COPTER_MODE_BRAKE):
        assert v.set_mode(0.0, mode) is A
        assert v.arm_disarm(0.0, True) is Result.DENIED
    assert v.set_mode(0.0, mav.COPTER_MODE_AUTO) is Result.DENIED  # not modelled: no missions
    for mode in (mav.COPTER_MODE_STABILIZE, mav.COPTER_MODE_ALT_HOLD, mav.COPTER_MODE_LOITER,
                 mav.COPTER_MODE_GUIDED):
        assert v.set_mode(0.0, mode) is A
        assert v.arm_disarm(0.0, True) is A
        assert v.arm_disarm(0.0, False) is A
    assert v.set_mode(0.0, mav.COPTER_MODE_LOITER) is A
    assert v.takeoff(0.0, 5.0) is Result.DENIED  # disarmed
    assert v.arm_disarm(0.0, True) is A
    assert v.takeoff(0.0, 5.0) is Result.DENIED  # not GUIDED
    assert v.set_mode(0.0, mav.COPTER_MODE_GUIDED) is A
    assert v.takeoff(0.0, -1.0) is Result.DENIED  # bad altitude
    assert not _vel(v, 0.0, vz=-1.0)  # on the ground GUIDED ignores setpoints
    v.advance(1.0)
    assert v.landed
    assert v.takeoff(1.0, 5.0) is A
    v.advance(12.0)
    assert v.mode.name == "GUIDED" and v.position[2] == pytest.approx(-5.0, abs=0.3)


def test_ardupilot_guided_velocity_timeout_stops_and_stays_guided() -> None:
    v, t = _ardupilot_airborne()
    v.drain_messages()
    last = _stream(v, t, t + 2.0, hz=10.0, vx=2.0)
    assert v.velocity[0] == pytest.approx(2.0, abs=0.05)
    v.advance(last + 0.4)
    assert v.velocity[0] > 1.9  # still flying the setpoint before the 0.5 s timeout
    v.advance(last + 2.5)
    assert abs(v.velocity[0]) < 0.1 and v.mode.name == "GUIDED" and not v.landed
    assert any("timed out" in m.text for m in v.drain_messages())
    x = v.position[0]
    v.advance(last + 6.0)
    assert v.position[0] == pytest.approx(x, abs=0.3)  # holds where it stopped
    # a new setpoint moves it again
    assert _vel(v, last + 6.0, vy=1.0)
    _stream(v, last + 6.1, last + 7.0, hz=10.0, vy=1.0)
    assert v.velocity[1] > 0.9


def test_ardupilot_guided_timeout_is_configurable() -> None:
    v, t = _ardupilot_airborne(guided_timeout_s=3.0)
    assert v.setpoint_timeout_s == 3.0
    last = _stream(v, t, t + 1.0, hz=10.0, vx=1.0)
    v.advance(last + 2.5)
    assert v.velocity[0] == pytest.approx(1.0, abs=0.05)
    v.advance(last + 5.0)
    assert abs(v.velocity[0]) < 0.1


def test_ardupilot_disarm_in_the_air_refused() -> None:
    v, t = _ardupilot_airborne(3.0)
    assert v.arm_disarm(t, False) is Result.DENIED and v.armed
    assert v.arm_disarm(t, False, fl.FORCE_DISARM_MAGIC) is A and not v.armed


# --- motion ---------------------------------------------------------------------------------
def test_velocity_integration_two_seconds_north() -> None:
    v, t = _px4_offboard_hover()
    x0, y0, z0 = v.position
    last = _stream(v, t, t + 2.0, vx=1.0)
    x, y, z = v.position
    # first order, tau 0.3 s: 2 - 0.3 * (1 - exp(-2 / 0.3)) = 1.70 m
    assert 1.5 < x - x0 < 2.0
    assert abs(y - y0) < 0.01 and abs(z - z0) < 0.05
    assert v.velocity[0] == pytest.approx(1.0, abs=0.02)
    assert last - t == pytest.approx(2.0)


def test_speed_and_acceleration_limits() -> None:
    v, t = _px4_offboard_hover()
    cfg = v.config
    _vel(v, t, vx=100.0, vz=-100.0)
    v.advance(t + 0.1)
    speed = math.dist(v.velocity, (0.0, 0.0, 0.0))
    assert speed <= cfg.max_accel * 0.1 + 1e-6
    _stream(v, t + 0.1, t + 5.0, vx=100.0, vz=-100.0)
    assert v.velocity[0] == pytest.approx(cfg.max_speed_xy, abs=1e-3)
    assert v.velocity[2] == pytest.approx(-cfg.max_speed_up, abs=1e-3)
    assert math.hypot(v.velocity[0], v.velocity[1]) <= cfg.max_speed_xy


def test_position_setpoint_flies_to_the_target() -> None:
    v, t = _px4_offboard_hover()
    target = (4.0, -3.0, -6.0)
    n = 0
    while n < 200:  # 10 s at 20 Hz
        v.setpoint(t + n * 0.05, mav.MAV_FRAME_LOCAL_NED, TYPEMASK_POSITION_ONLY, target,
                   (0.0, 0.0, 0.0))
        n += 1
    assert math.dist(v.position, target) < 0.1


def test_disarmed_vehicle_stays_on_the_ground() -> None:
    v = Vehicle(fl.PX4)
    last = _stream(v, 0.0, 2.0, vz=-2.0)
    assert v.position == (0.0, 0.0, 0.0) and v.velocity == (0.0, 0.0, 0.0)
    assert v.set_mode(last, PX4_OFFBOARD) is A and v.landed


# --- the real process over UDP on loopback ---------------------------------------------------
def _client() -> tuple[mavutil.mavfile, int]:
    """A ground station listening on a free loopback UDP port, and the port."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255,
                                      source_component=190, dialect="ardupilotmega")
    return conn, conn.port.getsockname()[1]


@pytest.fixture
def gcs() -> Iterator[tuple[mavutil.mavfile, int]]:
    conn, port = _client()
    try:
        yield conn, port
    finally:
        conn.close()


def _recv(conn: mavutil.mavfile, kind: str, timeout: float = 3.0,
          cond: Callable[[Any], bool] | None = None) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type=kind, blocking=True, timeout=deadline - time.monotonic())
        if m is not None and (cond is None or cond(m)):
            return m
    raise AssertionError(f"no {kind} within {timeout} s")


def _command(conn: mavutil.mavfile, command: int, *params: float,
             ack_command: int | None = None) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    ack = _recv(conn, "COMMAND_ACK",
                cond=lambda m: m.command == (command if ack_command is None else ack_command))
    return ack.result


def _count(conn: mavutil.mavfile, kind: str, seconds: float) -> int:
    n = 0
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        if conn.recv_match(type=kind, blocking=True, timeout=left) is not None:
            n += 1
    return n


def test_process_px4_heartbeat_modes_acks_and_intervals(gcs: tuple[Any, int]) -> None:
    conn, port = gcs
    with EmulatorProcess("px4", f"udpout:127.0.0.1:{port}") as emu:
        assert emu.local_address is not None and emu.local_address[0] == "127.0.0.1"
        hb = _recv(conn, "HEARTBEAT")
        assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.type == mav.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mav.MAV_AUTOPILOT_PX4
        assert hb.custom_mode == PX4_LOITER and mavutil.mode_string_v10(hb) == "LOITER"
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == mav.MAV_STATE_STANDBY

        ok, temp, denied = (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_TEMPORARILY_REJECTED,
                            mav.MAV_RESULT_DENIED)
        assert _command(conn, mav.MAV_CMD_DO_SET_MODE, 1, 6) == temp  # no stream
        assert _command(conn, mav.MAV_CMD_DO_SET_MODE, 1, 1) == ok  # MANUAL
        assert _command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == denied
        assert _command(conn, mav.MAV_CMD_DO_SET_MODE, 1, 4, 3) == ok  # AUTO.LOITER
        assert _command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok
        assert _command(conn, 31999) == mav.MAV_RESULT_UNSUPPORTED
        def climb() -> None:
            conn.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED,
                                                        TYPEMASK_VELOCITY_ONLY, 0, 0, 0,
                                                        0, 0, -1.0, 0, 0, 0, 0, 0)

        for _ in range(8):
            climb()
            time.sleep(0.05)
        assert _command(conn, mav.MAV_CMD_DO_SET_MODE, 1, 6) == ok
        deadline = time.monotonic() + 3.0  # keep streaming until a heartbeat says OFFBOARD
        while (hb := conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)) is None \
                or hb.custom_mode != PX4_OFFBOARD:
            assert time.monotonic() < deadline, "no OFFBOARD heartbeat"
            climb()
        assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == mav.MAV_STATE_ACTIVE
        # the stream stopped: back to AUTO.LOITER with a STATUSTEXT
        st = _recv(conn, "STATUSTEXT", cond=lambda m: "Failsafe" in m.text)
        assert st.severity == mav.MAV_SEVERITY_WARNING
        emu.wait_for(lambda s: s["mode"] == "AUTO.LOITER" and s["pos"][2] < -0.05, 3.0)

        # streams: ATTITUDE 10 Hz by default, 25 Hz on request, then off
        assert 5 <= _count(conn, "ATTITUDE", 1.0) <= 20
        assert _command(conn, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                        mav.MAVLINK_MSG_ID_ATTITUDE, 40_000) == ok
        assert 12 <= _count(conn, "ATTITUDE", 1.0) <= 40
        assert _command(conn, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                        mav.MAVLINK_MSG_ID_ATTITUDE, -1) == ok
        _count(conn, "ATTITUDE", 0.1)
        assert _count(conn, "ATTITUDE", 0.5) == 0
        assert _command(conn, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == denied
        assert _command(conn, mav.MAV_CMD_REQUEST_MESSAGE,
                        mav.MAVLINK_MSG_ID_ATTITUDE) == ok
        _recv(conn, "ATTITUDE", timeout=1.0)
        assert _command(conn, mav.MAV_CMD_REQUEST_MESSAGE,
                        mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == ok
        origin = _recv(conn, "GPS_GLOBAL_ORIGIN", timeout=1.0)
        assert (origin.latitude, origin.longitude, origin.altitude) == (446_000_000, 109_000_000,
                                                                        50_000)

        pos = _recv(conn, "LOCAL_POSITION_NED")
        glob = _recv(conn, "GLOBAL_POSITION_INT")
        assert pos.z < 0 and glob.relative_alt > 0
        assert glob.lat == pytest.approx(44.6e7, abs=1e3) and glob.hdg == 0
        assert abs(glob.alt - (50_000 + glob.relative_alt)) < 300  # mm, sampled apart
        assert emu.running
    assert emu.returncode == 0  # SIGTERM: a clean exit


def test_process_ardupilot_set_mode_takeoff_and_restart(gcs: tuple[Any, int]) -> None:
    conn, port = gcs
    emu = EmulatorProcess("ardupilot", f"udpout:127.0.0.1:{port}")
    try:
        emu.start()
        hb = _recv(conn, "HEARTBEAT")
        assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.custom_mode == mav.COPTER_MODE_STABILIZE
        ok = mav.MAV_RESULT_ACCEPTED
        # SET_MODE (ArduPilot style): acked with command = 11, SET_MODE's message id
        conn.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                               mav.COPTER_MODE_GUIDED)
        ack = _recv(conn, "COMMAND_ACK",
                    cond=lambda m: m.command == mav.MAVLINK_MSG_ID_SET_MODE)
        assert ack.result == ok and ack.target_system == 255 and ack.target_component == 190
        _recv(conn, "HEARTBEAT", cond=lambda m: m.custom_mode == mav.COPTER_MODE_GUIDED)
        assert _command(conn, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == \
            mav.MAV_RESULT_DENIED  # disarmed
        assert _command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ok
        assert _command(conn, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == ok
        emu.wait_for(lambda s: s["pos"][2] < -1.0, 4.0)
        assert _command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == \
            mav.MAV_RESULT_DENIED  # in the air
        first_pid = emu.pid

        # a crash and a restart: a new process, a new clock
        emu.restart(kill=True)
        assert emu.pid != first_pid
        hb = _recv(conn, "HEARTBEAT", cond=lambda m: m.custom_mode == 0)
        assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        att = _recv(conn, "ATTITUDE")
        assert att.time_boot_ms < 3000
        state = emu.wait_for(lambda s: True, 2.0)
        assert state["mode"] == "STABILIZE" and not state["armed"]
        assert state["pos"] == [0.0, 0.0, 0.0]

        # SIGINT is a clean exit too
        os.kill(emu.pid, signal.SIGINT)
        deadline = time.monotonic() + 3.0
        while emu.running and time.monotonic() < deadline:
            time.sleep(0.02)
        assert emu.returncode == 0
    finally:
        emu.kill()


def test_process_udpin_answers_whoever_sends() -> None:
    with EmulatorProcess("px4", "udpin:127.0.0.1:0", system_id=7) as emu:
        assert emu.local_address is not None
        host, port = emu.local_address
        assert host == "127.0.0.1" and port > 0
        conn = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=255,
                                          source_component=190, dialect="ardupilotmega")
        try:
            conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = _recv(conn, "HEARTBEAT")
            assert hb.get_srcSystem() == 7 and hb.autopilot == mav.MAV_AUTOPILOT_PX4
            conn.mav.command_long_send(7, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                       1, 0, 0, 0, 0, 0, 0)
            ack = _recv(conn, "COMMAND_ACK")
            assert ack.result == mav.MAV_RESULT_ACCEPTED
            conn.mav.command_long_send(3, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                       0, 0, 0, 0, 0, 0, 0)  # another system: ignored
            emu.wait_for(lambda s: s["armed"], 2.0)
            time.sleep(0.3)
            assert emu.state()["armed"]
        finally:
            conn.close()
