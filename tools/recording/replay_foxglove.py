"""`activeteleop replay FILE --foxglove`: the replay served to Foxglove, under its playback bar.

Beside publishing onto Zenoh, the replay serves every channel of the recording that has a
schema (the bus keys with their protobuf schemas, the recorder's Foxglove scene channels) over
a foxglove-sdk WebSocket server (``ws://127.0.0.1:8766`` by default, behind the viz service's
Origin gate, services/viz/origin_gate.py) that advertises the PlaybackControl and Time
capabilities and the recording's time range. Foxglove's or Lichtblick's playback bar then
pauses, resumes, seeks and changes the speed of the replay itself, on the bus as well: the
replay loop follows the shared tools.playback.PlaybackClock. Each answer is a PlaybackState
(status, position, speed, whether it sought, the request's id); the position is broadcast as
the server time while playing. Messages carry their recorded log times.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import foxglove
from foxglove.websocket import (
    Capability,
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
    ServerListener,
)

from activeteleop.services.recorder.recorder import channel_spec
from activeteleop.services.viz import origin_gate
from activeteleop.services.viz.internal_tls import make_internal_tls
from activeteleop.tools.recording import mcap_io
from activeteleop.tools.recording.playback import ENDED, PAUSED, PLAYING, PlaybackClock

DEFAULT_PORT = 8766
TIME_EVERY_NS = 50_000_000          # broadcast the position at most every 50 ms of wall time
_STATUS = {PLAYING: PlaybackStatus.Playing, PAUSED: PlaybackStatus.Paused,
           ENDED: PlaybackStatus.Ended}
_log = logging.getLogger(__name__)


def recording_schemas(files: list[Path]) -> dict[str, tuple[str, str, bytes]]:
    """topic -> (schema name, schema encoding, schema data) of the channels that have a
    schema: from each finished file's summary; the bus keys of a truncated one from the
    protocol's own descriptors (recorder.channel_spec)."""
    out: dict[str, tuple[str, str, bytes]] = {}
    for path in files:
        try:
            channels = mcap_io.channel_schemas(path)
        except Exception:  # a truncated file: no summary
            channels = {key: ("", "", b"") for key in mcap_io.topics([path])}
        for topic, schema in channels.items():
            if not schema[0]:
                spec = channel_spec(topic)
                schema = (spec.schema_name, spec.schema_encoding, spec.schema_data)
            if schema[0]:
                out.setdefault(topic, schema)
    return out


class ServeError(RuntimeError):
    """The server could not listen (the port is taken)."""


class FoxglovePlayback(ServerListener):
    """The server, its channels and the playback requests of the module doc."""

    def __init__(self, clock: PlaybackClock, cond: threading.Condition, files: list[Path], *,
                 host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 allowed_origins: tuple[str, ...] = origin_gate.DEFAULT_ALLOWED,
                 now: Callable[[], float] = time.monotonic) -> None:
        self.clock, self.cond, self.now = clock, cond, now
        self.schemas = recording_schemas(files)
        self.context = foxglove.Context()
        self.channels: dict[str, foxglove.Channel] = {}
        self.requests = 0
        self._last_time_wall = 0.0
        tls = make_internal_tls()
        try:
            self.server = foxglove.start_server(
                name="activeteleop replay", host="127.0.0.1", port=0, context=self.context,
                capabilities=[Capability.PlaybackControl, Capability.Time],
                server_listener=self, playback_time_range=(clock.start_ns, clock.end_ns),
                tls_cert=tls.cert_pem, tls_key=tls.key_pem)
        except RuntimeError as exc:
            raise ServeError(f"cannot start the Foxglove server: {exc}") from None
        self.gate = origin_gate.OriginGate(host, port, self.server.port, allowed_origins,
                                           upstream_tls=tls.client_context())
        try:
            self.port = self.gate.start()
        except (RuntimeError, OSError) as exc:
            self.server.stop()
            raise ServeError(f"cannot listen on {host}:{port}: {exc}") from None

    def state(self, request_id: str | None = None, did_seek: bool = False,
              now: float | None = None) -> PlaybackState:
        """The playback state at now (call with the condition held)."""
        return PlaybackState(status=_STATUS[self.clock.status],
                             current_time=self.clock.position(self.now() if now is None
                                                              else now),
                             playback_speed=self.clock.rate, did_seek=did_seek,
                             request_id=request_id)

    def on_playback_control_request(self, request: PlaybackControlRequest
                                    ) -> PlaybackState | None:
        now = self.now()
        with self.cond:
            self.requests += 1
            did_seek = request.seek_time is not None
            if did_seek:
                self.clock.seek(request.seek_time, now)
            if request.playback_speed > 0 and request.playback_speed != self.clock.rate:
                self.clock.set_rate(request.playback_speed, now)
            if request.playback_command == PlaybackCommand.Play:
                self.clock.play(now)
            else:
                self.clock.pause(now)
            self.cond.notify_all()
            state = self.state(request.request_id, did_seek, now)
        _log.info("playback request: %s at speed %.2f%s -> %s", request.playback_command,
                  request.playback_speed,
                  "" if not did_seek else f", seek to {request.seek_time}", state.status)
        return state

    def log(self, m: mcap_io.RecordedMessage) -> None:
        """Serve one replayed message, and the position now and then."""
        channel = self._channel(m.key, m.message_encoding)
        if channel is not None:
            channel.log(m.payload, log_time=m.log_time_ns)
        wall = self.now()
        if (wall - self._last_time_wall) * 1e9 >= TIME_EVERY_NS:
            self._last_time_wall = wall
            self.server.broadcast_time(m.log_time_ns)

    def _channel(self, topic: str, message_encoding: str) -> foxglove.Channel | None:
        if topic in self.channels:
            return self.channels[topic]
        schema = self.schemas.get(topic)
        channel = None
        if schema is not None:
            name, encoding, data = schema
            channel = foxglove.Channel(topic, schema=foxglove.Schema(
                name=name, encoding=encoding, data=data), message_encoding=message_encoding,
                context=self.context)
        self.channels[topic] = channel
        return channel

    def broadcast_state(self) -> None:
        """Tell the clients of a change they did not ask for (the end of the recording)."""
        with self.cond:
            state = self.state("")
        self.server.broadcast_playback_state(state)

    def stop(self) -> None:
        self.gate.stop()
        self.server.stop()
