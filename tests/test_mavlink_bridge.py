"""The mavlink-bridge process against the MAVLink vehicle emulator, over UDP on 127.0.0.1.

The bridge runs as `activeteleop run mavlink-bridge` joined to this test's Zenoh session; the
emulator (tools/mavlink_emulator) sends to the bridge's UDP port like PX4 SITL sends to 14540.
The test is the operator (VehicleCommand through tools/vehicle_cli) and the master
(VelocityCommand on master/command), and reads the vehicle's truth from the emulator's state
lines and what the bus sees from the bridge's UavState and VehicleStatus.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from support import interrupt

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.bus import vehicle as vehicle_cli
from activeteleop.tools.mavlink_emulator.process import EmulatorProcess

ROOT = Path(__file__).resolve().parents[1]
V = "uav1"
HEIGHT = 5.0   # flight height: a short takeoff (1.5 m/s climb)


class Bus:
    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.lock = threading.Lock()
        self.status: list[tuple[float, pb.VehicleStatus]] = []
        self.states: list[tuple[float, pb.UavState]] = []
        self.subs = [self._sub("mavlink-bridge", "vehicle", pb.VehicleStatus, self.status),
                     self._sub("uav-sim", "state", pb.UavState, self.states)]
        self.cmd_stamper = codec.HeaderStamper("master")

    def _sub(self, service, topic, mtype, out):
        key = keys.key(V, service, topic)
        decoder = codec.Decoder(mtype)

        def on_sample(sample):
            msg = decoder(sample.payload, key=key)
            if msg is not None:
                with self.lock:
                    out.append((time.monotonic(), msg))

        return self.session.declare_subscriber(key, on_sample)

    def last_status(self) -> pb.VehicleStatus | None:
        with self.lock:
            return self.status[-1][1] if self.status else None

    def wait_status(self, predicate, timeout_s: float) -> pb.VehicleStatus:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.last_status()
            if st is not None and predicate(st):
                return st
            time.sleep(0.05)
        raise AssertionError(f"no such VehicleStatus within {timeout_s} s; last: "
                             f"{self.last_status()}")

    def operator(self, action: str, altitude: float = 0.0) -> None:
        vehicle_cli.send(self.session, V, action, altitude, wait_s=0.3, out=lambda _: None)

    def command(self, v_east: float, v_north: float, seconds: float) -> None:
        """The master: v_s at 50 Hz for `seconds`."""
        key = keys.key(V, "master", "command")
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = messages.velocity_command(self.cmd_stamper.header(time.time_ns()),
                                            [v_east, v_north])
            self.session.put(key, codec.encode(msg), encoding=codec.encoding(pb.VelocityCommand))
            time.sleep(0.02)


@contextlib.contextmanager
def running_bridge(tmp_path, url: str, extra: str = ""):
    """(bus, bridge process): the bridge on `url` (with the `extra` settings lines), joined to
    this test's Zenoh session."""
    port = zenoh_config.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    config = tmp_path / "bridge.toml"
    config.write_text(f'[mavlink-bridge]\nurl = "{url}"\n'
                      f"flight_height_m = {HEIGHT}\nheartbeat_timeout_s = 1.5\n"
                      "reconnect_s = 1.0\n" + extra)
    env = dict(os.environ, **{zenoh_config.ENV_CONNECT: endpoint,
                              zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                              zenoh_config.ENV_VEHICLE: V, "ACTIVETELEOP_LOG": "info"})
    env.pop(zenoh_config.ENV_CONFIG, None)
    log = open(tmp_path / "bridge.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "activeteleop", "run", "mavlink-bridge",
                             "--config", str(config)], cwd=ROOT, env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    bus = Bus(session)
    try:
        bus.wait_status(lambda st: True, 20.0)
        yield bus, proc
    finally:
        interrupt(proc)
        for sub in bus.subs:
            sub.undeclare()
        session.close()
        log.close()
        print((tmp_path / "bridge.log").read_text()[-3000:])


@pytest.fixture
def bridge(tmp_path):
    """(bus, bridge UDP port, bridge process), the bridge listening on udpin."""
    mav_port = zenoh_config.free_port()
    with running_bridge(tmp_path, f"udpin:127.0.0.1:{mav_port}") as (bus, proc):
        yield bus, mav_port, proc


def _ned(state) -> np.ndarray:
    return np.asarray(state["pos"], dtype=float)


def test_px4_offboard_after_the_stream_moves_east_and_north_holds_and_recovers(bridge):
    bus, mav_port, proc = bridge
    with EmulatorProcess("px4", f"udpout:127.0.0.1:{mav_port}") as emu:
        st = bus.wait_status(lambda s: s.connected and s.autopilot == "px4", 10.0)
        assert st.mode == "AUTO.LOITER" and not st.armed

        # ENGAGE at once: OFFBOARD only after >= 1 s of setpoints at the vehicle
        bus.operator("engage")
        offboard = emu.wait_for(lambda s: s["mode"] == "OFFBOARD", 8.0)
        assert offboard["t"] - offboard["first_setpoint_t"] >= 1.0
        bus.operator("hold")
        emu.wait_for(lambda s: s["mode"] == "AUTO.LOITER", 5.0)

        # arm, take off, engage: nothing of it happened on the bridge's own
        bus.operator("arm")
        emu.wait_for(lambda s: s["armed"], 5.0)
        assert _ned(emu.state())[2] == pytest.approx(0.0, abs=0.05)   # armed, still down
        bus.operator("takeoff", HEIGHT)
        emu.wait_for(lambda s: s["mode"] == "AUTO.LOITER" and s["pos"][2] < -HEIGHT + 0.5,
                     15.0)
        bus.operator("engage")
        emu.wait_for(lambda s: s["mode"] == "OFFBOARD", 5.0)

        # east: NED +y; the bus sees ENU +x
        p0 = _ned(emu.state())
        t0 = time.monotonic()
        bus.command(1.0, 0.0, 2.0)
        d = _ned(emu.state()) - p0
        assert d[1] > 1.0 and abs(d[0]) < 0.2 and abs(d[2]) < 0.3, d
        with bus.lock:
            enu = [messages.vector(m.position_m) for t, m in bus.states if t >= t0]
        assert enu[-1][0] - enu[0][0] > 1.0 and abs(enu[-1][1] - enu[0][1]) < 0.2
        assert enu[-1][2] == pytest.approx(HEIGHT, abs=0.5)           # ENU up = altitude

        # north: NED +x; the vehicle still carries the east velocity while it turns (up to
        # about 0.4 m of east drift, measured 0.30-0.41 m), a wrong axis would give 2 m
        p1 = _ned(emu.state())
        bus.command(0.0, 1.0, 2.0)
        d = _ned(emu.state()) - p1
        assert d[0] > 1.0 and abs(d[1]) < 0.6, d

        # the master stops: zero setpoints, still streamed: it stops and stays OFFBOARD
        time.sleep(1.5)
        s1 = emu.state()
        time.sleep(1.0)
        s2 = emu.state()
        assert np.linalg.norm(s2["vel"][:2]) < 0.1 and s2["mode"] == "OFFBOARD"
        assert np.linalg.norm(_ned(s2)[:2] - _ned(s1)[:2]) < 0.1
        assert not bus.last_status().command_fresh

        # the vehicle restarts: lost, back, telemetry again
        emu.kill()
        bus.wait_status(lambda s: not s.connected, 6.0)
        emu.restart()
        st = bus.wait_status(lambda s: s.connected and s.reconnections >= 1, 10.0)
        assert st.mode == "AUTO.LOITER" and not st.armed      # a new vehicle: nothing re-done
        t_back = time.monotonic()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with bus.lock:
                fresh = [m for t, m in bus.states if t > t_back]
            if len(fresh) > 5:
                break
            time.sleep(0.1)
        assert len(fresh) > 5, "no telemetry after the restart"
        assert emu.state()["mode"] == "AUTO.LOITER" and not emu.state()["armed"]
    assert proc.poll() is None, "the bridge died"


def test_ardupilot_guided_takeoff_and_a_north_command(bridge):
    bus, mav_port, _ = bridge
    with EmulatorProcess("ardupilot", f"udpout:127.0.0.1:{mav_port}") as emu:
        bus.wait_status(lambda s: s.connected and s.autopilot == "ardupilot", 10.0)
        bus.operator("engage")
        emu.wait_for(lambda s: s["mode"] == "GUIDED", 5.0)
        bus.operator("arm")
        emu.wait_for(lambda s: s["armed"], 5.0)
        bus.operator("takeoff", HEIGHT)
        emu.wait_for(lambda s: s["pos"][2] < -HEIGHT + 0.5, 15.0)
        p0 = _ned(emu.state())
        bus.command(0.0, 1.0, 2.0)
        d = _ned(emu.state()) - p0
        assert d[0] > 1.0 and abs(d[1]) < 0.2, d
        acks = {s.last_ack_result for _, s in bus.status}
        assert "ACCEPTED" in acks


def test_a_reopenable_link_is_reopened_after_the_vehicle_restarts(tmp_path):
    """The bridge sends first (udpout) to a vehicle that listens (udpin), like a companion
    computer to a serial or TCP autopilot: after a loss it reopens its link."""
    mav_port = zenoh_config.free_port()
    with running_bridge(tmp_path, f"udpout:127.0.0.1:{mav_port}") as (bus, proc), \
            EmulatorProcess("ardupilot", f"udpin:127.0.0.1:{mav_port}") as emu:
        bus.wait_status(lambda s: s.connected and s.autopilot == "ardupilot", 10.0)
        emu.kill()
        bus.wait_status(lambda s: not s.connected, 6.0)
        emu.restart()
        st = bus.wait_status(lambda s: s.connected and s.reconnections >= 1, 15.0)
        assert st.mode == "STABILIZE"
    log = (tmp_path / "bridge.log").read_text()
    assert "reopening udpout:" in log and proc.returncode == 0


def test_a_bad_setting_names_the_field(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text('[mavlink-bridge]\nsetpoint_hz = 5.0\n')
    done = subprocess.run([sys.executable, "-m", "activeteleop", "run", "mavlink-bridge",
                           "--config", str(config)], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2 and "setpoint_hz must be >= 20" in done.stderr
    config.write_text('[mavlink-bridge]\nurl = 5\n')
    done = subprocess.run([sys.executable, "-m", "activeteleop", "run", "mavlink-bridge",
                           "--config", str(config)], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr == f"activeteleop run mavlink-bridge: {config}: mavlink-bridge.url: " \
        "expected a string, got an integer (5)\n"


def test_a_spoofed_position_from_another_source_is_ignored_and_counted(bridge):
    """A second sender on the bridge's listening port claims the vehicle's system id with
    another component, or another system: its LOCAL_POSITION_NED (500 m north) never becomes
    the UavState, and the bridge counts it per source in its drops."""
    from pymavlink import mavutil

    bus, mav_port, _ = bridge
    drops: list[pb.ServiceStatus] = []
    key = keys.key(V, "mavlink-bridge", "status")
    decoder = codec.Decoder(pb.ServiceStatus)
    sub = bus.session.declare_subscriber(
        key, lambda s: drops.append(m) if (m := decoder(s.payload, key=key)) else None)
    with EmulatorProcess("px4", f"udpout:127.0.0.1:{mav_port}"):
        bus.wait_status(lambda s: s.connected and s.autopilot == "px4", 10.0)
        spoofers = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{mav_port}",
                                               source_system=sysid, source_component=compid)
                    for sysid, compid in ((1, 2), (7, 1))]
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < 2.5:
                for spoofer in spoofers:
                    spoofer.mav.local_position_ned_send(0, 500.0, 0.0, -5.0, 0.0, 0.0, 0.0)
                time.sleep(0.02)
        finally:
            for spoofer in spoofers:
                spoofer.close()
        time.sleep(2.5)                       # the next ServiceStatus (every 2 s)
    sub.undeclare()
    with bus.lock:
        states = [m for t, m in bus.states if t >= t0]
    assert states and all(abs(m.position_m.y) < 50.0 for m in states)
    counted = drops[-1].drops_by_key
    assert counted["mavlink/1/2"] > 50 and counted["mavlink/7/1"] > 50



@pytest.mark.parametrize("vehicle_key,connects", [("same", True), (None, False),
                                                  ("other", False)])
def test_with_signing_only_a_vehicle_signing_with_the_same_key_is_heard(tmp_path, vehicle_key,
                                                                         connects):
    (tmp_path / "same.key").write_text("correct horse battery staple\n")
    (tmp_path / "other.key").write_text("a" * 64 + "\n")
    mav_port = zenoh_config.free_port()
    extra = f'signing_key_file = "{tmp_path / "same.key"}"\n'
    args = [] if vehicle_key is None else ["--signing-key", str(tmp_path / f"{vehicle_key}.key")]
    with running_bridge(tmp_path, f"udpin:127.0.0.1:{mav_port}", extra) as (bus, _), \
            EmulatorProcess("px4", f"udpout:127.0.0.1:{mav_port}", extra_args=args):
        if connects:
            bus.wait_status(lambda s: s.connected and s.autopilot == "px4", 10.0)
            bus.operator("arm")
            bus.wait_status(lambda s: s.armed, 5.0)         # the vehicle heard the signed ARM
        else:
            time.sleep(3.0)
            assert not bus.last_status().connected and bus.last_status().autopilot == ""
