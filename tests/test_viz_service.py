"""The `viz` service (services.viz.service): the live bus served to Foxglove over WebSocket.

Unit tests of the bounded queue, the bridge (lazy channels, drop counting) and the settings
checks, and one end-to-end test: a real `activeteleop run viz` process on loopback Zenoh, a
publisher in this process, and a client speaking the Foxglove WebSocket protocol
(foxglove_ws_client.py; the Origin checks with a bare WebSocket).
"""

from __future__ import annotations

import base64
import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import foxglove
import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_ws_client import SUBPROTOCOL, FoxgloveClient
from google.protobuf import descriptor_pb2
from viz_process import running_viz

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.viz import service
from activeteleop.services.viz.service import OVERFLOW, SampleQueue, VizBridge

ROOT = Path(__file__).resolve().parents[1]
V = "uav1"
T0 = 1_700_000_000_000_000_000


def _stamper() -> codec.HeaderStamper:
    return codec.HeaderStamper("test")


def _force(st: codec.HeaderStamper, t: int, fx: float = 0.5) -> bytes:
    return codec.encode(messages.assistive_force(st.header(t), [fx, -0.25], [0.0, 0.0], 3))


def _uav(st: codec.HeaderStamper, t: int, x: float = 1.0) -> bytes:
    return codec.encode(messages.uav_state(st.header(t), [x, 2.0], [0.5, -0.1], 10.0,
                                           hovering=False))


def _pixels(width: int = 64, height: int = 48) -> np.ndarray:
    """A deterministic rgb8 test pattern."""
    y, x = np.mgrid[0:height, 0:width]
    return np.stack([x * 4 % 256, y * 5 % 256, (x + y) % 256], axis=-1).astype(np.uint8)


# ---- SampleQueue ---------------------------------------------------------------------------

def test_sample_queue_is_bounded_in_items_and_bytes_and_never_blocks():
    q = SampleQueue(max_items=3, max_bytes=100)
    assert q.put("a", 40) and q.put("b", 40)
    t = time.monotonic()
    assert not q.put("c", 40)                 # 120 bytes > 100: refused, at once
    assert q.put("d", 20)
    assert not q.put("e", 0)                  # 3 items
    assert time.monotonic() - t < 0.1
    assert [q.get(0.0) for _ in range(3)] == ["a", "b", "d"]
    assert q.get(0.01) is None
    assert q.put("huge", 1000)                # alone in an empty queue: taken
    q.close()
    assert not q.put("late", 1)
    assert q.closing and not q.finished
    assert q.get(0.0) == "huge" and q.get(0.0) is None and q.finished


# ---- VizBridge -----------------------------------------------------------------------------

def test_bridge_counts_overflow_drops_per_key_for_the_service_status():
    drops = codec.DropCounters(interval_s=60.0)
    bridge = VizBridge(foxglove.Context(), drops, queue_messages=2, queue_bytes=10**6)
    key = keys.key(V, "estimator", "force")
    st = _stamper()
    results = [bridge.offer(key, _force(st, T0 + i), T0 + i) for i in range(5)]
    assert results == [True, True, False, False, False]   # the worker never ran
    assert drops.by_key() == {key: 3} and drops.by_kind() == {OVERFLOW: 3}
    assert (bridge.received, bridge.overflowed) == (5, 3)
    status = messages.service_status(st.header(T0), drops.by_key())
    assert dict(status.drops_by_key) == {key: 3}


def test_bridge_makes_channels_lazily_raw_and_scene():
    drops = codec.DropCounters()
    bridge = VizBridge(foxglove.Context(), drops)
    st = _stamper()
    force_key = keys.key(V, "estimator", "force")
    uav_key = keys.key(V, "uav-sim", "state")
    assert bridge.channels == {}
    bridge.handle(force_key, _force(st, T0), T0)   # no UAV yet: the scene has no arrow
    assert set(bridge.channels) == {force_key}
    bridge.handle(uav_key, _uav(st, T0 + 1), T0 + 1)
    assert set(bridge.channels) == {force_key, uav_key, "/tf", f"/{V}/scene"}
    assert bridge.channels[force_key].schema_name() == "activeteleop.v1.AssistiveForce"
    assert bridge.channels[force_key].message_encoding == "protobuf"
    assert bridge.channels["/tf"].schema_name() == "foxglove.FrameTransforms"
    assert bridge.channels[f"/{V}/scene"].schema_name() == "foxglove.SceneUpdate"
    bridge.handle("someone/else/blob", b"xyz", T0 + 2)      # no type: not served
    assert bridge.channels["someone/else/blob"] is None
    bridge.handle(force_key, b"\xff garbage", T0 + 3)      # raw: served as is; scene: a drop
    assert drops.count(force_key) == 1
    assert bridge.logged == 4 + 1


def test_the_camera_image_is_converted_only_while_someone_views_it(monkeypatch):
    import cv2

    encoded = []
    real = cv2.imencode
    monkeypatch.setattr(cv2, "imencode", lambda *a, **k: (encoded.append(1), real(*a, **k))[1])
    bridge = VizBridge(foxglove.Context(), codec.DropCounters(), raw=False)
    st = _stamper()
    image_key = keys.key(V, "uav-sim", "camera/image")
    image = codec.encode(messages.camera_image(st.header(T0), _pixels(), "rgb8"))
    bridge.handle(image_key, image, T0)        # the first one advertises the channel
    assert f"/{V}/camera/image" in bridge.channels and len(encoded) == 1
    for i in range(5):                         # no client subscribed: no JPEG
        bridge.handle(image_key, image, T0 + i + 1)
    assert len(encoded) == 1
    channel = bridge.channels[f"/{V}/camera/image"]

    class Subscribed:                          # the channel once a client subscribed
        def has_sinks(self) -> bool:
            return True

        def log(self, *args, **kwargs) -> None:
            channel.log(*args, **kwargs)

    bridge.channels[f"/{V}/camera/image"] = Subscribed()
    bridge.handle(image_key, image, T0 + 10)
    assert len(encoded) == 2


def test_bridge_raw_or_scene_only():
    st = _stamper()
    uav_key = keys.key(V, "uav-sim", "state")
    raw_only = VizBridge(foxglove.Context(), codec.DropCounters(), scene=False)
    raw_only.handle(uav_key, _uav(st, T0), T0)
    assert set(raw_only.channels) == {uav_key}
    scene_only = VizBridge(foxglove.Context(), codec.DropCounters(), raw=False)
    scene_only.handle(uav_key, _uav(st, T0), T0)
    assert set(scene_only.channels) == {"/tf", f"/{V}/scene"}


def test_bridge_worker_serves_what_was_queued_before_close():
    bridge = VizBridge(foxglove.Context(), codec.DropCounters())
    st = _stamper()
    key = keys.key(V, "estimator", "force")
    for i in range(50):
        assert bridge.offer(key, _force(st, T0 + i), T0 + i)
    bridge.start()
    bridge.close(timeout_s=10.0)
    assert bridge.handled == 50 and bridge.logged == 50
    assert not bridge.offer(key, _force(st, T0 + 99), T0 + 99)   # closed: refused, no drop
    assert bridge.drops.count() == 0 and bridge.received == 50


# ---- settings ------------------------------------------------------------------------------

def test_default_settings_are_the_issue_s():
    s = service.load(None)
    assert (s.host, s.port, s.keys, s.raw, s.scene) == (
        "127.0.0.1", 8765, ("activeteleop/v1/**",), True, True)


def test_settings_from_toml(tmp_path):
    path = tmp_path / "viz.toml"
    path.write_text('[viz]\nport = 0\nkeys = ["activeteleop/v1/uav1/**"]\nraw = false\n')
    s = service.load(path)
    assert (s.port, s.keys, s.raw, s.scene) == (0, ("activeteleop/v1/uav1/**",), False, True)


@pytest.mark.parametrize(("text", "field"), [
    ('port = "x"', "viz.port"),
    ('image_format = "png"', "viz.image_format"),
    ("port = 70000", "viz.port"),
    ("port = true", "viz.port"),
    ("host = 5", "viz.host"),
    ('keys = "activeteleop/v1/**"', "viz.keys"),
    ("keys = []", "viz.keys"),
    ('raw = "yes"', "viz.raw"),
    ("queue_messages = 0", "viz.queue_messages"),
    ("prot = 8765", "prot"),
    ("raw = false\nscene = false", "nothing to serve"),
    ('operator = true\nhost = "0.0.0.0"', "viz.host must be a loopback address"),
    ("input_hz = 0", "viz.input_hz"),
])
def test_a_bad_setting_is_an_error_naming_it(tmp_path, capsys, text, field):
    path = tmp_path / "viz.toml"
    path.write_text(f"[viz]\n{text}\n")
    with pytest.raises(ValueError, match=re.escape(field)):
        service.load(path)
    assert service.main(str(path)) == 2
    assert field in capsys.readouterr().err


def test_the_cli_reports_a_bad_setting_and_exits_2(tmp_path):
    path = tmp_path / "viz.toml"
    path.write_text('[viz]\nport = "x"\n')
    proc = subprocess.run([sys.executable, "-m", "activeteleop", "run", "viz", "--config",
                           str(path)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert f"{path}: viz.port: expected an integer, got a string ('x')" in proc.stderr
    assert "Traceback" not in proc.stderr


# ---- a real viz process, a publisher and a Foxglove WebSocket client ---------------------------

class _Publisher:
    """Publishes a small stack's worth of messages at 20 Hz until stopped."""

    def __init__(self, session) -> None:
        self.stop = threading.Event()
        self.pixels = _pixels()
        self.forces: list[bytes] = []
        self._pubs = {(s, t): session.declare_publisher(keys.key(V, s, t)) for s, t in (
            ("uav-sim", "state"), ("uav-sim", "camera/image"), ("uav-sim", "camera/calibration"),
            ("estimator", "force"), ("master", "state"))}
        self._st = {k: codec.HeaderStamper(k[0]) for k in self._pubs}
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _put(self, which: tuple[str, str], make, *args, **kwargs) -> bytes:
        msg = make(self._st[which].header(time.time_ns()), *args, **kwargs)
        payload = codec.encode(msg)
        self._pubs[which].put(payload, encoding=codec.encoding(msg))
        return payload

    def _run(self) -> None:
        i = 0
        while not self.stop.wait(0.05):
            self._put(("uav-sim", "state"), messages.uav_state, [0.1 * i, 0.0], [1.0, 0.0],
                      10.0, hovering=False)
            self._put(("uav-sim", "camera/calibration"), messages.camera_calibration, 64, 48,
                      50.0, 50.0, 32.0, 24.0)
            self._put(("uav-sim", "camera/image"), messages.camera_image, self.pixels, "rgb8")
            self.forces.append(self._put(("estimator", "force"), messages.assistive_force,
                                         [0.01 * i, -0.02], [0.0, 0.0], 4))
            self._put(("master", "state"), messages.master_state, np.zeros(6), np.zeros(6),
                      np.zeros(6), np.arange(6.0), feedback_enabled=True, force_fresh=True)
            i += 1

    def close(self) -> None:
        self.stop.set()
        self._thread.join(timeout=5)
        for pub in self._pubs.values():
            pub.undeclare()


@pytest.fixture
def viz_process(tmp_path):
    """(process, WebSocket port, stdout lines, Zenoh session, stderr file) of `activeteleop run viz`
    joined to a session of this process on loopback; the process is killed at teardown."""
    # raw images: the exact pixels through the whole pipe (JPEG is scene.py's, tested there)
    with running_viz(tmp_path, 'image_format = "raw"\n') as running:
        yield running


def _recv_json(ws, timeout_s: float) -> dict:
    frame = ws.recv(timeout=timeout_s)
    assert isinstance(frame, str), f"expected a JSON text frame, got {len(frame)} bytes"
    return json.loads(frame)


def _message_names(schema_b64: str) -> set[str]:
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    return {f"{f.package}.{m.name}" for f in fds.file for m in f.message_type}


def test_viz_process_serves_the_bus_to_a_foxglove_websocket_client(viz_process):
    from websockets.sync.client import connect

    proc, port, lines, session, stderr = viz_process
    image_topic = f"/{V}/camera/image"
    force_key = keys.key(V, "estimator", "force")
    wanted = {"/tf", f"/{V}/scene", image_topic, f"/{V}/camera/calibration", force_key,
              keys.key(V, "master", "state"), keys.key(V, "uav-sim", "state")}
    from websockets.exceptions import InvalidStatus

    # a page of another site in the operator's browser may not open the server (origin_gate)
    with pytest.raises(InvalidStatus) as refused:
        connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10,
                origin="http://evil.example", proxy=None)
    assert refused.value.response.status_code == 403
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10,
                 origin="https://app.foxglove.dev", proxy=None) as web_app:
        assert _recv_json(web_app, 10.0)["op"] == "serverInfo"   # Foxglove's web app may
    publisher = _Publisher(session)
    try:
        with FoxgloveClient(port, timeout=20.0) as client:
            info = client.server_info()
            assert info["op"] == "serverInfo" and info["name"] == service.SERVER_NAME
            channels = {topic: client.wait_channel(topic) for topic in sorted(wanted)}

            image = channels[image_topic]
            assert (image["encoding"], image["schemaName"], image["schemaEncoding"]) == (
                "protobuf", "foxglove.RawImage", "protobuf")
            assert "foxglove.RawImage" in _message_names(image["schema"])
            force = channels[force_key]
            assert (force["encoding"], force["schemaName"], force["schemaEncoding"]) == (
                "protobuf", "activeteleop.v1.AssistiveForce", "protobuf")
            assert "activeteleop.v1.AssistiveForce" in _message_names(force["schema"])
            assert channels[f"/{V}/scene"]["schemaName"] == "foxglove.SceneUpdate"
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"

            image_payload, log_time = client.wait_message(client.subscribe(image_topic))
            force_payload, _ = client.wait_message(client.subscribe(force_key))
    finally:
        publisher.close()

    assert abs(log_time - time.time_ns()) < 60 * 10**9   # the bus clock (arrival time)
    img = RawImage.FromString(image_payload)
    assert (img.width, img.height, img.encoding, img.step) == (64, 48, "rgb8", 64 * 3)
    assert img.frame_id == f"{V}/camera"
    np.testing.assert_array_equal(
        np.frombuffer(img.data, np.uint8).reshape(48, 64, 3), publisher.pixels)
    assert force_payload in publisher.forces                # the bus bytes, untouched
    assert pb.AssistiveForce.FromString(force_payload).header.source == "estimator"

    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 0, stderr.read_text()[-2000:]
    assert lines.wait_for(r"viz: \d+ samples, \d+ dropped", 5.0)
    assert "Origin 'http://evil.example' not allowed" in stderr.read_text()


def test_only_native_clients_and_listed_origins_may_open_the_viz_server():
    from activeteleop.services.viz.origin_gate import DEFAULT_ALLOWED, origin_allowed

    assert origin_allowed(None, DEFAULT_ALLOWED)                     # a desktop app, a script
    assert origin_allowed("https://app.foxglove.dev", DEFAULT_ALLOWED)
    for origin in ("http://evil.example", "null", "", "https://app.foxglove.dev.evil.example"):
        assert not origin_allowed(origin, DEFAULT_ALLOWED), origin
    assert origin_allowed("http://localhost:8080", ("http://localhost:8080",))
