"""foxglove-sdk features driven by a client speaking the Foxglove WebSocket protocol
(foxglove_ws_client.py) against real processes on loopback Zenoh: the viz service's vehicle
services and Teleop input through the pilot's seat (services/viz/operator_station.py), and the
playback bar of `activeteleop replay --foxglove` (tools/recording/replay_foxglove.py)."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import time

import pytest
from foxglove_ws_client import FoxgloveClient
from support import interrupt
from viz_process import ROOT, Lines, V, running_viz

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.recorder.recorder import McapRecorder


def _subscriber(session, service: str, topic: str, message_type) -> queue.Queue:
    got: queue.Queue = queue.Queue()
    decode = codec.Decoder(message_type)

    def on_sample(sample) -> None:
        msg = decode(sample.payload.to_bytes(), key=str(sample.key_expr))
        if msg is not None:
            got.put(msg)

    session.declare_subscriber(keys.key(V, service, topic), on_sample)
    return got


def _drain(q: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


def _call(client: FoxgloveClient, action: str, request: dict) -> dict:
    return json.loads(client.call_service(f"/{V}/vehicle/{action}",
                                          json.dumps(request).encode()))


@pytest.fixture
def operator_viz(tmp_path):
    with running_viz(tmp_path, "operator = true\ninput_hz = 50.0\n") as running:
        yield running


def test_vehicle_services_need_the_pilot_and_a_confirmation(operator_viz):
    _, port, _, session, _ = operator_viz
    commands = _subscriber(session, "operator", "vehicle-command", pb.VehicleCommand)
    with FoxgloveClient(port) as pilot, FoxgloveClient(port) as viewer:
        assert "services" in pilot.server_info()["capabilities"]
        names = {f"/{V}/vehicle/{a}" for a in ("arm", "takeoff", "engage", "hold", "land",
                                                "disarm")}
        for name in names:
            pilot.wait_service(name)
        schema = pilot.services()[f"/{V}/vehicle/arm"]["request"]
        assert schema["encoding"] == "json" and schema["schemaEncoding"] == "jsonschema"
        first = _call(pilot, "arm", {})
        assert first["status"] == "confirm" and "Arm the motors?" in first["text"]
        assert _call(viewer, "arm", {"confirm": first["token"]})["status"] == "refused"
        time.sleep(0.5)
        assert _drain(commands) == []                   # nothing sent yet
        assert _call(pilot, "arm", {"confirm": first["token"]})["status"] == "sent"
        msg = commands.get(timeout=5.0)
        assert msg.action == pb.VEHICLE_ACTION_ARM
        assert _call(pilot, "arm", {"confirm": first["token"]})["status"] == "refused"
        raw = pilot.call_service(f"/{V}/vehicle/land", b"{not json")
        assert json.loads(raw)["status"] == "refused"
        time.sleep(0.5)
        assert _drain(commands) == []                   # a replay and garbage send nothing


def _twist(x: float) -> bytes:
    return json.dumps({"linear": {"x": x, "y": 0.0, "z": 0.0},
                       "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}).encode()


def test_the_teleop_panel_is_the_pilots_input_with_the_dead_man_and_time_outs(operator_viz):
    _, port, _, session, _ = operator_viz
    inputs = _subscriber(session, "operator", "input", pb.OperatorInput)
    with FoxgloveClient(port) as client:
        channel = client.advertise("/cmd_vel", "json", "geometry_msgs/Twist")
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:                   # the panel at 20 Hz, "up" held
            client.publish(channel, _twist(1.0))
            time.sleep(0.05)
        held = _drain(inputs)
        assert held and all(m.header.source == "viz" for m in held)
        pressed = [m for m in held if m.deadman]
        assert pressed, [(m.deadman, m.deflection) for m in held]
        assert (pressed[-1].deflection.x, pressed[-1].deflection.y) == (0.0, 1.0)
        assert pressed[-1].device == "foxglove-teleop"
        time.sleep(0.4)                                   # released: no message for 400 ms
        after = _drain(inputs)
        assert after and not after[-1].deadman
        assert (after[-1].deflection.x, after[-1].deflection.y) == (0.0, 0.0)
        client.publish(channel, _twist(1.0))
        client.unadvertise(channel)                       # the panel closed
        time.sleep(0.3)
        assert not _drain(inputs)[-1].deadman


def test_without_operator_the_viz_server_offers_no_services_nor_publishing(tmp_path):
    with running_viz(tmp_path) as (_, port, _, _, _), FoxgloveClient(port) as client:
        capabilities = client.server_info()["capabilities"]
        assert "services" not in capabilities and "clientPublish" not in capabilities


# ---- replay under Foxglove's playback bar -------------------------------------------------

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def _recording(path):
    st = codec.HeaderStamper("test")
    rec = McapRecorder(path, chunk_size=4096)
    for i in range(300):                                  # 30 s at 10 Hz
        t = T0 + i * 100 * MS
        rec.write(keys.key(V, "uav-sim", "state"), codec.encode(messages.uav_state(
            st.header(t), [float(i), 0.0], [1.0, 0.0], 32.0, hovering=False)), log_time_ns=t)
    rec.close()
    return path


@pytest.fixture
def replay_process(tmp_path):
    from activeteleop.services.runtime import zenoh_config

    src = _recording(tmp_path / "flight.mcap")
    env = dict(os.environ, **{zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                              "ACTIVETELEOP_LOG": "warning"})
    env.pop(zenoh_config.ENV_CONNECT, None)
    env.pop(zenoh_config.ENV_CONFIG, None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "activeteleop", "replay", str(src), "--foxglove",
         "--foxglove-port", "0", "--wait", "0", "--quiet"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = Lines(proc.stdout)
        m = lines.wait_for(r"Foxglove WebSocket server on ws://127\.0\.0\.1:(\d+)", 30.0)
        assert m, f"no port: {lines.seen}, rc {proc.poll()}"
        yield proc, int(m.group(1)), lines
    finally:
        interrupt(proc)


def test_the_playback_bar_pauses_seeks_and_sets_the_speed_of_a_replay(replay_process):
    proc, port, lines = replay_process
    with FoxgloveClient(port) as client:
        info = client.server_info()
        assert {"playbackControl", "time"} <= set(info["capabilities"])
        assert info["dataStartTime"] == {"sec": T0 // 10**9, "nsec": 0}
        sub = client.subscribe(keys.key(V, "uav-sim", "state"))
        _, first = client.wait_message(sub)
        client.playback_control("pause", 1.0, request_id="p1")
        paused = client.wait_playback_state("p1")
        assert paused.status == "paused" and not paused.did_seek
        time.sleep(0.3)
        while True:                                       # what was in flight
            try:
                client.wait_message(sub, timeout=0.2)
            except TimeoutError:
                break
        with pytest.raises(TimeoutError):
            client.wait_message(sub, timeout=1.0)         # paused: nothing more
        target = T0 + 20_000 * MS
        client.playback_control("play", 4.0, seek_time_ns=target, request_id="s1")
        sought = client.wait_playback_state("s1")
        assert (sought.status, sought.did_seek, sought.speed) == ("playing", True, 4.0)
        assert sought.current_time == target
        _, log_time = client.wait_message(sub)
        assert target <= log_time <= target + 500 * MS    # the replay went on from there
        t0 = time.monotonic()
        stamps = [client.wait_message(sub)[1] for _ in range(20)]
        elapsed = time.monotonic() - t0
        assert stamps == sorted(stamps)
        # 4x: 2 s of recording in about 0.5 s of wall time; 1x would take 2 s
        assert (stamps[-1] - log_time) / 1e9 / elapsed > 2.0, elapsed
        times = [client.wait_time()]                      # the server time, in order
        while times[-1] < target:
            times.append(client.wait_time())
        assert times[-1] <= target + 3_000 * MS
    assert proc.poll() is None                            # still serving until interrupted


# ---- parameters: the live settings ---------------------------------------------------------

def test_parameters_are_the_running_services_settings_and_read_only(tmp_path):
    from activeteleop.services.runtime import live_settings

    with running_viz(tmp_path, "queue_messages = 512\n") as (_, port, _, session, _):
        estimator = live_settings.serve(session, keys.key(V, "estimator", keys.SETTINGS_TOPIC),
                                        {"k_a": 2.0, "keys": ["a", "b"], "sizes": [1, 2.5]})
        try:
            with FoxgloveClient(port) as client:
                assert "parameters" in client.server_info()["capabilities"]
                values = {p["name"]: p.get("value")
                          for p in client.get_parameters([], request_id="all")}
                assert values[f"{V}/viz/queue_messages"] == 512.0        # the file's value
                assert values[f"{V}/viz/operator"] is False
                assert values[f"{V}/estimator/k_a"] == 2.0
                assert values[f"{V}/estimator/keys"] == ["a", "b"]
                assert values[f"{V}/estimator/sizes"] == [1.0, 2.5]
                one = client.get_parameters([f"{V}/estimator/k_a"], request_id="one")
                assert [p["name"] for p in one] == [f"{V}/estimator/k_a"]
                client.send_json("setParameters", id="set",
                                 parameters=[{"name": f"{V}/estimator/k_a", "value": 9.0}])
                reply = client.wait_op("parameterValues", id="set")
                assert [p["value"] for p in reply["parameters"]] == [2.0]   # unchanged
        finally:
            estimator.undeclare()


def test_parameter_names_leave_out_the_instance_unless_two_runs_answer():
    from activeteleop.services.viz.parameters import settings_parameters

    one = settings_parameters({(V, "master", "88f1"): {"operator": "foxglove"}})
    assert [(p.name, p.get_value()) for p in one] == [(f"{V}/master/operator", "foxglove")]
    two = settings_parameters({(V, "camera", "a"): {"rate_hz": 30}, (V, "camera", "b"): {}})
    assert [p.name for p in two] == [f"{V}/camera@a/rate_hz"]
    mixed = settings_parameters({(V, "x", ""): {"table": {"a": 1}, "mixed": [1, "a"]}})
    assert {p.name: p.get_value() for p in mixed} == {f"{V}/x/mixed": '[1, "a"]',
                                                      f"{V}/x/table": '{"a": 1}'}
