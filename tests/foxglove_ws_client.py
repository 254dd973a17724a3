"""A Foxglove WebSocket protocol client for tests: the Foxglove app's side of the connection.

It drives a foxglove-sdk 0.30.3 WebSocket server the way the app does. The messages follow the
"Foxglove WebSocket protocol v1" specification (docs/spec.md of github.com/foxglove/ws-protocol,
removed from its main branch in July 2025 and still in its history) and, for the two messages the
spec never listed (playback control request, playback state), the SDK's own encodings
(rust/foxglove/src/protocol/common/ of github.com/foxglove/foxglove-sdk, read at 0.26 and
checked by round trips against a 0.30.3 server).

Subprotocol: the client offers ``foxglove.sdk.v1``, the one SDK servers (and foxglove_bridge 3.x)
speak to the Foxglove app. The SDK answers ``foxglove.websocket.v1`` alone with HTTP 400, and it
prefers ``foxglove.sdk.v1.1`` when offered, whose ``advertise`` moves schemas into a
per-connection table (``schemas`` and ``schemaId``); this client reads inline schemas only.

Text frames are JSON objects with an ``op``. Binary frames start with a one-byte opcode and their
integers are little-endian (layouts beside the opcodes below). A reader thread queues every frame
and keeps the advertised channels and services; each ``wait_*`` method takes the first queued
frame that matches and leaves the rest, so a reply that came early is never lost.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import struct
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"

# server -> client
MESSAGE_DATA = 0x01           # u32 subscription id, u64 log time ns, payload
TIME = 0x02                   # u64 timestamp ns
SERVICE_CALL_RESPONSE = 0x03  # u32 service id, u32 call id, u32 n, encoding[n], payload
PLAYBACK_STATE = 0x05         # u8 status, u64 current time ns, f32 speed, u8 did seek,
#                               u32 n, request id[n] (n = 0: none)
# client -> server
CLIENT_MESSAGE_DATA = 0x01    # u32 client channel id, payload
SERVICE_CALL_REQUEST = 0x02   # u32 service id, u32 call id, u32 n, encoding[n], payload
PLAYBACK_CONTROL = 0x03       # u8 command, f32 speed, u8 has seek, u64 seek time ns (0 if none),
#                               u32 n, request id[n]

PLAYBACK_COMMANDS = {"play": 0, "pause": 1}
PLAYBACK_STATUSES = ("playing", "paused", "buffering", "ended")

Frame = dict[str, Any] | bytes  # a JSON op, or a binary message with its opcode byte


class ServiceCallError(Exception):
    """The server's ``serviceCallFailure`` reply to a service call."""

    def __init__(self, message: str, service_id: int, call_id: int) -> None:
        super().__init__(message)
        self.message, self.service_id, self.call_id = message, service_id, call_id


@dataclass(frozen=True)
class PlaybackState:
    """A decoded server playback state message."""

    status: str  # one of PLAYBACK_STATUSES
    current_time: int
    speed: float
    did_seek: bool
    request_id: str | None


def decode_playback_state(frame: bytes) -> PlaybackState:
    """Decode a binary playback state message (opcode byte included)."""
    status, current_time, speed, did_seek, n = struct.unpack_from("<BQfBI", frame, 1)
    request_id = frame[19:19 + n].decode() if n else None
    return PlaybackState(PLAYBACK_STATUSES[status], current_time, speed, bool(did_seek),
                         request_id)


class FoxgloveClient:
    """A Foxglove WebSocket client connected to ``ws://host:port`` while used as a context."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout: float = 10.0) -> None:
        self.url, self.timeout = f"ws://{host}:{port}", timeout
        self._cond = threading.Condition()
        self._frames: list[Frame] = []
        self._channels: dict[int, dict[str, Any]] = {}
        self._services: dict[int, dict[str, Any]] = {}
        self._server_info: dict[str, Any] = {}
        self._closed = False
        self._ids = itertools.count(1)  # subscription, client channel and call ids

    def __enter__(self) -> FoxgloveClient:
        self._stack = contextlib.ExitStack()
        self._ws = self._stack.enter_context(connect(
            self.url, subprotocols=[SUBPROTOCOL], open_timeout=self.timeout, max_size=None,
            proxy=None))
        self._reader = threading.Thread(target=self._read, name="foxglove-ws-client", daemon=True)
        self._reader.start()
        try:
            self.wait_op("serverInfo")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()
        self._reader.join(self.timeout)

    def _read(self) -> None:
        try:
            for raw in self._ws:
                frame: Frame = json.loads(raw) if isinstance(raw, str) else raw
                with self._cond:
                    if isinstance(frame, dict):
                        self._track(frame)
                    self._frames.append(frame)
                    self._cond.notify_all()
        except ConnectionClosed:
            pass
        finally:
            with self._cond:
                self._closed = True
                self._cond.notify_all()

    def _track(self, msg: dict[str, Any]) -> None:
        op = msg["op"]
        if op == "serverInfo":
            self._server_info = msg
        elif op == "advertise":
            self._channels.update({c["id"]: c for c in msg["channels"]})
        elif op == "unadvertise":
            for i in msg["channelIds"]:
                self._channels.pop(i, None)
        elif op == "advertiseServices":
            self._services.update({s["id"]: s for s in msg["services"]})
        elif op == "unadvertiseServices":
            for i in msg["serviceIds"]:
                self._services.pop(i, None)

    def _until(self, ready: Callable[[], Any], what: str, timeout: float | None) -> Any:
        """Wait (holding the lock) until ``ready()`` returns something other than None."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        with self._cond:
            while (result := ready()) is None:
                left = deadline - time.monotonic()
                if self._closed or left <= 0:
                    state = "connection closed" if self._closed else "timed out"
                    raise TimeoutError(f"{state} waiting for {what}")
                self._cond.wait(left)
            return result

    def wait_frame(self, match: Callable[[Frame], bool], what: str = "a frame",
                   timeout: float | None = None) -> Frame:
        """Take the first queued frame ``match`` accepts, waiting for one to arrive."""
        def take() -> Frame | None:
            for i, frame in enumerate(self._frames):
                if match(frame):
                    return self._frames.pop(i)
            return None
        return self._until(take, what, timeout)

    def wait_op(self, op: str, timeout: float | None = None, **fields: Any) -> dict[str, Any]:
        """Take the next JSON message with this ``op`` (and these field values)."""
        def match(f: Frame) -> bool:
            return isinstance(f, dict) and f["op"] == op and all(
                f.get(k) == v for k, v in fields.items())
        return self.wait_frame(match, f"op {op!r} {fields or ''}", timeout)

    def wait_binary(self, opcode: int, match: Callable[[bytes], bool] = lambda b: True,
                    timeout: float | None = None) -> bytes:
        """Take the next binary message with this opcode; returns it, opcode byte included."""
        return self.wait_frame(lambda f: isinstance(f, bytes) and f[0] == opcode and match(f),
                               f"binary opcode {opcode:#04x}", timeout)

    def send_json(self, op: str, **fields: Any) -> None:
        """Send one JSON op."""
        self._ws.send(json.dumps({"op": op, **fields}))

    def server_info(self) -> dict[str, Any]:
        """The latest ``serverInfo`` message."""
        with self._cond:
            return self._server_info

    def channels(self) -> dict[str, dict[str, Any]]:
        """The server's advertised channels, by topic."""
        with self._cond:
            return {c["topic"]: c for c in self._channels.values()}

    def services(self) -> dict[str, dict[str, Any]]:
        """The server's advertised services (``id``, ``request``, ``response``...), by name."""
        with self._cond:
            return {s["name"]: s for s in self._services.values()}

    def wait_channel(self, topic: str, timeout: float | None = None) -> dict[str, Any]:
        """The advertisement of ``topic``, waiting for it."""
        return self._until(lambda: self.channels().get(topic), f"channel {topic!r}", timeout)

    def wait_service(self, name: str, timeout: float | None = None) -> dict[str, Any]:
        """The advertisement of service ``name``, waiting for it."""
        return self._until(lambda: self.services().get(name), f"service {name!r}", timeout)

    def subscribe(self, topic: str, timeout: float | None = None) -> int:
        """Subscribe to ``topic`` once advertised; returns the subscription id."""
        channel_id, sub_id = self.wait_channel(topic, timeout)["id"], next(self._ids)
        self.send_json("subscribe", subscriptions=[{"id": sub_id, "channelId": channel_id}])
        return sub_id

    def unsubscribe(self, sub_id: int) -> None:
        """End a subscription."""
        self.send_json("unsubscribe", subscriptionIds=[sub_id])

    def wait_message(self, sub_id: int, timeout: float | None = None) -> tuple[bytes, int]:
        """The next message on a subscription: (payload, log time ns)."""
        frame = self.wait_binary(
            MESSAGE_DATA, lambda f: struct.unpack_from("<I", f, 1)[0] == sub_id, timeout)
        return frame[13:], struct.unpack_from("<Q", frame, 5)[0]

    def call_service(self, name: str, payload: bytes, encoding: str = "json",
                     timeout: float | None = None) -> bytes:
        """Call a service; returns the response payload or raises ServiceCallError."""
        service_id, call_id = self.wait_service(name, timeout)["id"], next(self._ids)
        enc = encoding.encode()
        self._ws.send(struct.pack("<BIII", SERVICE_CALL_REQUEST, service_id, call_id, len(enc))
                      + enc + payload)

        def reply(f: Frame) -> bool:
            if isinstance(f, dict):
                return f["op"] == "serviceCallFailure" and f["callId"] == call_id
            return f[0] == SERVICE_CALL_RESPONSE and struct.unpack_from("<I", f, 5)[0] == call_id
        frame = self.wait_frame(reply, f"the reply to call {call_id} of {name!r}", timeout)
        if isinstance(frame, dict):
            raise ServiceCallError(frame["message"], frame["serviceId"], call_id)
        n = struct.unpack_from("<I", frame, 9)[0]
        return frame[13 + n:]

    def advertise(self, topic: str, encoding: str = "json",
                  schema_name: str = "geometry_msgs/Twist") -> int:
        """Advertise a client channel (capability clientPublish); returns its id."""
        channel_id = next(self._ids)
        self.send_json("advertise", channels=[
            {"id": channel_id, "topic": topic, "encoding": encoding, "schemaName": schema_name}])
        return channel_id

    def publish(self, channel_id: int, payload: bytes) -> None:
        """Send one message on an advertised client channel."""
        self._ws.send(struct.pack("<BI", CLIENT_MESSAGE_DATA, channel_id) + payload)

    def unadvertise(self, channel_id: int) -> None:
        """Withdraw a client channel."""
        self.send_json("unadvertise", channelIds=[channel_id])

    def get_parameters(self, names: Iterable[str], request_id: str = "get",
                       timeout: float | None = None) -> list[dict[str, Any]]:
        """Ask for parameters (all if ``names`` is empty); returns the reply's parameters."""
        self.send_json("getParameters", parameterNames=list(names), id=request_id)
        return self.wait_op("parameterValues", timeout, id=request_id)["parameters"]

    def playback_control(self, command: Literal["play", "pause"], speed: float = 1.0,
                         seek_time_ns: int | None = None, request_id: str = "playback") -> None:
        """Send a playback control request (capability playbackControl)."""
        rid = request_id.encode()
        self._ws.send(struct.pack("<BBfBQI", PLAYBACK_CONTROL, PLAYBACK_COMMANDS[command], speed,
                                  seek_time_ns is not None, seek_time_ns or 0, len(rid)) + rid)

    def wait_playback_state(self, request_id: str | None = None,
                            timeout: float | None = None) -> PlaybackState:
        """The next playback state (the one answering ``request_id``, if given)."""
        frame = self.wait_binary(
            PLAYBACK_STATE,
            lambda f: request_id is None or decode_playback_state(f).request_id == request_id,
            timeout)
        return decode_playback_state(frame)

    def wait_time(self, timeout: float | None = None) -> int:
        """The next server time message, in ns (capability time)."""
        return struct.unpack_from("<Q", self.wait_binary(TIME, timeout=timeout), 1)[0]
