"""`activeteleop run viz`: the live bus in Foxglove, over foxglove-sdk's WebSocket server.

A passive Zenoh shell, built like the recorder: it subscribes to key expressions (default
``activeteleop/v1/**``) and serves what arrives to Foxglove (the app connects to
``ws://127.0.0.1:8765``, "Open connection" -> "Foxglove WebSocket"):

- with ``raw`` (the default) every bus key is served as a channel of its own, named after the
  key, with the payload exactly as it was on the bus and the protobuf schema embedded
  (recorder.channel_spec, the same channels as in a recording), so the Plot panel can plot any
  field, e.g. ``activeteleop/v1/uav1/estimator/force.f_a_n.x``; keys without a known type are
  not served (Foxglove could not decode them);
- with ``scene`` (the default) every sample also goes through services.viz.scene.FoxgloveScenes
  and its Foxglove channels are served (``/tf``, ``/<vehicle>/scene``,
  ``/<vehicle>/camera/image``, ``/<vehicle>/camera/calibration``, ``/<vehicle>/estimation``),
  so the 3D and Image panels show the UAV, its path, the map, the force and the camera image.

Every message is logged at its arrival time on the bus clock (``time.time_ns()``), the
recorder's log time. Channels belong to a foxglove.Context of the service's own (not the SDK's
global one) and are made lazily, at the first message of their topic, so Foxglove sees exactly
the topics that exist on the bus.

This is a visualisation: it must never slow the bus. The Zenoh callbacks only copy the payload
into a bounded queue (``queue_messages`` samples and ``queue_bytes`` payload bytes; a 640x480
rgb8 image is 0.9 MB, 30 of them a second) and never block: when the queue is full the sample
is dropped and counted in the node's DropCounters under its key (kind ``overflow``), which the
periodic ServiceStatus publishes (``drops_by_key``) like every service's decoder drops. One
worker thread decodes, converts and logs; payloads FoxgloveScene cannot decode, and conversions
that fail, are counted there too. foxglove-sdk itself keeps a bounded backlog per client and
drops the oldest data for a slow client, so a slow browser does not slow this process either.

The liveliness token is declared only once the server is listening (the port is logged and
printed, which matters with ``port = 0``: any free port). SIGINT/SIGTERM undeclare the
subscribers, stop the worker and the server and close the session. The Foxglove layout
``deploy/foxglove/activeteleop-layout.json`` (tools.foxglove_layout) arranges these channels in
a 3D, an Image and Plot panels.

Settings (TOML table ``[viz]``, see settings.load_settings; every value is type-checked and a
bad one is an error naming its field): ``host`` ("127.0.0.1"), ``port`` (8765; 0 = any free
port), ``keys``, ``raw``, ``scene``, ``queue_messages``, ``queue_bytes``, ``image_format``
(``jpeg``, the default, or ``raw``: the camera image of the scene channels, see scene.py).
"""

from __future__ import annotations

import collections
import ipaddress
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import foxglove
from foxglove import Parameter
from foxglove.websocket import Capability, ServerListener

from activeteleop.protocol import codec, keys
from activeteleop.services.recorder.recorder import channel_spec
from activeteleop.services.runtime import live_settings, zenoh_node
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import ZenohNode
from activeteleop.services.viz import origin_gate
from activeteleop.services.viz.internal_tls import make_internal_tls
from activeteleop.services.viz.operator_station import OperatorStation
from activeteleop.services.viz.parameters import settings_parameters
from activeteleop.services.viz.scene import IMAGE_FORMATS, FoxgloveScenes, SceneConfig

SERVICE = "viz"
#: The worker's item that asks for the scenes' staleness labels, and how often it is queued.
TICK = "\x00staleness"
STALENESS_PERIOD_S = 0.5
SERVER_NAME = "activeteleop viz"
DEFAULT_KEYS = (f"{keys.PREFIX}/{keys.VERSION}/**",)
#: The drop kind of a sample that found the queue full.
OVERFLOW = "overflow"
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VizSettings:
    """The service's settings (module doc); `check_settings` validates a loaded instance."""

    host: str = "127.0.0.1"
    port: int = 8765
    keys: tuple[str, ...] = DEFAULT_KEYS
    raw: bool = True
    scene: bool = True
    queue_messages: int = 1024
    queue_bytes: int = 64 * 1024 * 1024
    image_format: str = "jpeg"
    allowed_origins: tuple[str, ...] = origin_gate.DEFAULT_ALLOWED
    operator: bool = False
    input_hz: float = 50.0
    idle_release_s: float = 30.0
    takeoff_altitude_m: float = 0.0


def check_settings(s: VizSettings) -> VizSettings:
    """s with keys as a tuple, or ValueError naming the first bad field (the types were
    checked by settings.load_settings; these are the ranges)."""

    def fail(name: str, expected: str) -> None:
        raise ValueError(f"{SERVICE}.{name} must be {expected}, got {getattr(s, name)!r}")

    if not s.host:
        fail("host", "a non-empty string")
    if not 0 <= s.port <= 65535:
        fail("port", "in 0..65535 (0: any free port)")
    if not s.keys or not all(s.keys):
        fail("keys", "a non-empty list of key expressions")
    for name in ("queue_messages", "queue_bytes"):
        if getattr(s, name) < 1:
            fail(name, "at least 1")
    if not 1.0 <= s.input_hz <= 1000.0:
        fail("input_hz", "in 1..1000 Hz")
    if not s.idle_release_s > 0:
        fail("idle_release_s", "above 0 s")
    if not s.takeoff_altitude_m >= 0:
        fail("takeoff_altitude_m", "at least 0 m (0: the vehicle's own take-off height)")
    if s.image_format not in IMAGE_FORMATS:
        fail("image_format", f"one of {', '.join(IMAGE_FORMATS)}")
    if s.operator and not ipaddress.ip_address(
            "127.0.0.1" if s.host == "localhost" else s.host).is_loopback:
        fail("host", "a loopback address with operator = true (the vehicle services and the "
                     "Teleop input are for this host's pilot; across hosts use the link)")
    if not (s.raw or s.scene):
        raise ValueError(f"{SERVICE}.raw and {SERVICE}.scene are both false: nothing to serve")
    return replace(s, keys=tuple(s.keys))


def load(config: str | Path | None) -> VizSettings:
    """The settings of a TOML file (None: the defaults), checked; ValueError if bad (naming
    the file and the field)."""
    s = load_settings(config, SERVICE, VizSettings())
    try:
        return check_settings(s)
    except ValueError as exc:
        raise ValueError(f"{config}: {exc}" if config is not None else str(exc)) from None


class SampleQueue:
    """A FIFO bounded in items and in payload bytes whose `put` never blocks (it refuses).

    An item larger than max_bytes on its own is still taken when the queue is empty, so one
    oversized payload is late rather than never served."""

    def __init__(self, max_items: int, max_bytes: int) -> None:
        self.max_items = int(max_items)
        self.max_bytes = int(max_bytes)
        self._items: collections.deque[tuple[Any, int]] = collections.deque()
        self._bytes = 0
        self._closed = False
        self._cond = threading.Condition()

    def put(self, item: Any, nbytes: int) -> bool:
        """Queue item (nbytes of payload); False, at once, if full or closed."""
        with self._cond:
            if self._closed:
                return False
            if self._items and (len(self._items) >= self.max_items
                                or self._bytes + nbytes > self.max_bytes):
                return False
            self._items.append((item, nbytes))
            self._bytes += nbytes
            self._cond.notify()
            return True

    def get(self, timeout_s: float | None = None) -> Any | None:
        """The oldest item, waiting up to timeout_s; None on time-out or once closed and
        empty (what was queued before `close` is still handed out)."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout_s)
            if not self._items:
                return None
            item, nbytes = self._items.popleft()
            self._bytes -= nbytes
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closing(self) -> bool:
        """True once `close` was called."""
        with self._cond:
            return self._closed

    @property
    def finished(self) -> bool:
        """True once closed and empty."""
        with self._cond:
            return self._closed and not self._items

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class VizBridge:
    """Bus samples -> Foxglove channels of one foxglove.Context (see the module doc).

    `on_sample` is the Zenoh callback (copy, queue or drop, never block); `handle` does the
    work for one sample and runs in the worker thread (`start`), or directly in tests. Drops
    (queue overflow, undecodable payloads, failed conversions) are counted in `drops`."""

    def __init__(self, context: foxglove.Context, drops: codec.DropCounters, *,
                 raw: bool = True, scene: bool = True, image_format: str = "jpeg",
                 queue_messages: int = 1024,
                 queue_bytes: int = 64 * 1024 * 1024,
                 clock: Callable[[], int] = zenoh_node.now_ns) -> None:
        self.context = context
        self.drops = drops
        self.raw = raw
        self.scenes = FoxgloveScenes(SceneConfig(image_format=image_format), drops,
                                     self.has_viewers) if scene else None
        self.clock = clock
        self.queue = SampleQueue(queue_messages, queue_bytes)
        #: topic -> its channel, or None for a topic that is not served (no schema, error).
        self.channels: dict[str, foxglove.Channel | None] = {}
        self.received = 0     # samples offered by the callbacks
        self.overflowed = 0   # of which dropped: queue full
        self.handled = 0      # samples the worker took
        self.logged = 0       # messages logged to Foxglove channels (raw and scene)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def has_viewers(self, topic: str) -> bool:
        """Whether a Foxglove client takes topic (True before its channel exists, so that its
        first message advertises it)."""
        channel = self.channels.get(topic, ...)
        return channel is ... or (channel is not None and channel.has_sinks())

    # ---- Zenoh side (callback threads) ---------------------------------------------------

    def on_sample(self, sample: Any) -> None:
        """Zenoh callback: queue (key, payload, arrival ns), or count a drop if full."""
        self.offer(str(sample.key_expr), sample.payload.to_bytes(), self.clock())

    def offer(self, key: str, payload: bytes, t_ns: int) -> bool:
        """Queue one sample without blocking; False (counted as an overflow) if full."""
        ok = self.queue.put((key, payload, t_ns), len(payload))
        if not ok and self.queue.closing:
            return False  # shutting down: not a drop
        with self._lock:
            self.received += 1
            if not ok:
                self.overflowed += 1
        if not ok:
            self.drops.drop(key, OVERFLOW, f"viz queue full ({len(self.queue)} samples)")
        return ok

    # ---- worker --------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="viz-worker", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self.queue.get(timeout_s=0.5)
            if item is None:
                if self.queue.finished:
                    return
                continue
            self.handle(*item)

    def tick(self, now_ns: int) -> None:
        """Ask the worker for the scenes' staleness labels (FoxgloveScene.staleness)."""
        if self.scenes is not None:
            self.queue.put((TICK, b"", now_ns), 0)

    def handle(self, key: str, payload: bytes, t_ns: int) -> None:
        """Serve one sample: its raw channel and the scene channels it gives."""
        if key == TICK:
            for m in self.scenes.staleness(t_ns):
                channel = self._channel(m.topic, m.schema_name, m.schema_encoding,
                                        m.schema_data, m.message_encoding)
                if channel is not None:
                    channel.log(m.payload, log_time=t_ns)
            return
        self.handled += 1
        try:
            if self.raw:
                channel = self._raw_channel(key)
                if channel is not None:
                    channel.log(payload, log_time=t_ns)
                    self.logged += 1
            if self.scenes is not None:
                for m in self.scenes.on_payload(key, payload):
                    channel = self._channel(m.topic, m.schema_name, m.schema_encoding,
                                            m.schema_data, m.message_encoding)
                    if channel is not None:
                        channel.log(m.payload, log_time=t_ns)
                        self.logged += 1
        except Exception as exc:  # one bad sample must not stop the worker
            self.drops.drop(key, "error", f"{type(exc).__name__}: {exc}")

    def _raw_channel(self, key: str) -> foxglove.Channel | None:
        if key in self.channels:
            return self.channels[key]
        spec = channel_spec(key)
        if not spec.schema_name:
            _log.info("not serving %s: no message type for this key", key)
            self.channels[key] = None
            return None
        return self._channel(key, spec.schema_name, spec.schema_encoding, spec.schema_data,
                             spec.message_encoding)

    def _channel(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
                 message_encoding: str) -> foxglove.Channel | None:
        """The channel of topic, made at its first message (the first schema given wins)."""
        if topic in self.channels:
            return self.channels[topic]
        try:
            channel = foxglove.Channel(
                topic, schema=foxglove.Schema(name=schema_name, encoding=schema_encoding,
                                              data=schema_data),
                message_encoding=message_encoding, context=self.context)
        except Exception:
            _log.exception("cannot make the Foxglove channel %s; not serving it", topic)
            channel = None
        else:
            _log.debug("serving %s (%s)", topic, schema_name)
        self.channels[topic] = channel
        return channel

    def close(self, timeout_s: float = 5.0) -> None:
        """Refuse new samples, serve what is queued (up to timeout_s), stop the worker."""
        self.queue.close()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            if self._thread.is_alive():
                _log.warning("the viz worker did not finish within %.1f s", timeout_s)


class VizListener(ServerListener):
    """foxglove-sdk's callbacks: the live settings as read-only parameters."""

    def __init__(self, session, settings_timeout_s: float = 1.0) -> None:
        self.session = session
        self.settings_timeout_s = settings_timeout_s

    def on_get_parameters(self, client, param_names: list[str],
                          request_id: str | None = None) -> list[Parameter]:
        answers = live_settings.ask(self.session, timeout_s=self.settings_timeout_s)
        return settings_parameters(answers, param_names)

    def on_set_parameters(self, client, parameters: list[Parameter],
                          request_id: str | None = None) -> list[Parameter]:
        _log.warning("Foxglove client %d tried to set %s: the settings are read-only",
                     client.id, ", ".join(p.name for p in parameters))
        return self.on_get_parameters(client, [p.name for p in parameters], request_id)


class OperatorListener(VizListener):
    """VizListener, and the Teleop panel's client channels to the operator station."""

    def __init__(self, station: OperatorStation, session) -> None:
        super().__init__(session)
        self.station = station

    def on_client_advertise(self, client, channel) -> None:
        self.station.on_client_advertise(client, channel)

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self.station.on_client_unadvertise(client, client_channel_id)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        self.station.on_message_data(client, client_channel_id, data)


def serve(s: VizSettings, stop: threading.Event | None = None) -> int:
    """Serve the bus until SIGINT/SIGTERM or `stop`; returns the exit code."""
    context = foxglove.Context()
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    bridge = VizBridge(context, zn.drops, raw=s.raw, scene=s.scene, image_format=s.image_format,
                       queue_messages=s.queue_messages, queue_bytes=s.queue_bytes)
    station = OperatorStation(zn, idle_release_s=s.idle_release_s,
                              takeoff_altitude_m=s.takeoff_altitude_m) if s.operator else None
    capabilities = [Capability.Parameters]
    if station is not None:
        capabilities += [Capability.Services, Capability.ClientPublish]
    server = None
    gate: origin_gate.OriginGate | None = None
    try:
        try:
            tls = make_internal_tls()
            listener = (VizListener(zn.session) if station is None
                        else OperatorListener(station, zn.session))
            server = foxglove.start_server(
                name=SERVER_NAME, host="127.0.0.1", port=0, context=context,
                capabilities=capabilities, server_listener=listener,
                supported_encodings=["json"] if station else None,
                services=station.services() if station else None,
                tls_cert=tls.cert_pem, tls_key=tls.key_pem)
            gate = origin_gate.OriginGate(
                s.host, s.port, server.port, tuple(s.allowed_origins),
                on_refused=lambda origin: zn.drops.drop(
                    "websocket/origin", "refused", f"Origin {origin!r} not allowed"),
                upstream_tls=tls.client_context())
            port = gate.start()
        except (RuntimeError, OSError) as exc:  # FoxgloveError; the port is taken
            _log.error("cannot start the Foxglove WebSocket server on %s:%d: %s", s.host,
                       s.port, exc)
            print(f"viz: cannot listen on {s.host}:{s.port}: {exc}", file=sys.stderr,
                  flush=True)
            return 1
        bridge.start()
        for pattern in s.keys:
            zn.subscribe_raw(pattern, bridge.on_sample)
        _log.info("serving %s to Foxglove on ws://%s:%d (raw %s, scene %s, operator %s)",
                  ", ".join(s.keys), s.host, port, s.raw, s.scene, s.operator)
        print(f"viz: Foxglove WebSocket server on ws://{s.host}:{port}"
              + (" (vehicle services and the Teleop panel on)" if station else ""), flush=True)
        zn.ready()
        period = 1.0 / s.input_hz if station else 0.2
        next_tick = time.monotonic()
        while not zn.stop.is_set() and not (stop is not None and stop.is_set()):
            if station is not None:
                station.publish_input()
            if time.monotonic() >= next_tick:
                next_tick += STALENESS_PERIOD_S
                bridge.tick(zenoh_node.now_ns())
            zn.stop.wait(period)
    finally:
        zn.unsubscribe()
        bridge.close()
        if gate is not None:
            gate.stop()
        if server is not None:
            server.stop()
        zn.close()
    served = sum(c is not None for c in bridge.channels.values())
    _log.info("stopped: %d samples received, %d dropped (queue full), %d decode/conversion "
              "drops, %d messages logged on %d channels", bridge.received, bridge.overflowed,
              zn.drops.count() - bridge.overflowed, bridge.logged, served)
    print(f"viz: {bridge.received} samples, {bridge.overflowed} dropped (queue full), "
          f"{bridge.logged} Foxglove messages on {served} channels", flush=True)
    return 0


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    try:
        s = load(config)
    except (ValueError, OSError) as exc:
        print(f"activeteleop run viz: {exc}", file=sys.stderr)
        return 2
    return serve(s)
