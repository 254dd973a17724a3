"""MCAP writing of raw bus samples (no Zenoh here; the service feeds it).

`McapRecorder.write(key, payload, log_time_ns, publish_time_ns, sequence)` appends one message:

- one MCAP channel per key expression (topic = the key, metadata ``{"key": key}``), and one per
  extra channel written with its own ChannelSpec (the Foxglove channels, topics beginning
  with ``/``, which no Zenoh key can);
- a key of a known type (``codec.message_type_for_key``: codec.TOPIC_TYPES or a service's
  status) gets message encoding ``protobuf`` and the schema ``codec.file_descriptor_set(type)``
  named after the message's full name (one schema record per type and file); any other key gets
  a schema-less channel (schema id 0) with message encoding ``application/octet-stream``;
- the payload is stored as given (never decoded);
- chunked (``chunk_size`` bytes, uncompressed), zstd-compressed, with CRCs and indexes, so a file
  cut short (recorder killed) can still be read up to its last complete chunk (tools.mcap_io).

Rotation. Without ``max_bytes`` and ``max_duration_s`` everything goes to ``path`` itself. With
either, the files are ``<stem>-0000<suffix>``, ``<stem>-0001<suffix>``, ... next to ``path``
(``out/run.mcap`` -> ``out/run-0000.mcap``, ``out/run-0001.mcap``): a new file is started before
a message whose log time is ``max_duration_s`` or more past the first message of the current
file, or once the current file's size on disk has reached ``max_bytes`` (data reaches the disk a
chunk at a time, so a file may exceed ``max_bytes`` by about one compressed chunk). Each file is
complete on its own (its schemas and channels are written again). `close()` finishes the current
file (summary, footer) and closes it. Thread-safe (one lock).
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from activeteleop.protocol import codec

RAW_ENCODING = "application/octet-stream"
#: The MCAP profile of our recordings: protobuf payloads on bus keys (not ROS 2's, whose
#: recordings tools such as rosbags expect CDR; `activeteleop export ros2` is for those).
PROFILE = "activeteleop"
LIBRARY = "activeteleop-recorder"
DEFAULT_CHUNK_SIZE = 1024 * 1024


@dataclass(frozen=True)
class ChannelSpec:
    """How one key is recorded: its schema name ('' for raw), encodings and schema blob."""

    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str


def channel_spec(key: str) -> ChannelSpec:
    """The channel of a key: protobuf with its embedded schema, or raw bytes without one."""
    try:
        mtype = codec.message_type_for_key(key)
    except ValueError:
        return ChannelSpec("", "", b"", RAW_ENCODING)
    return ChannelSpec(mtype.DESCRIPTOR.full_name, SchemaEncoding.Protobuf,
                       codec.file_descriptor_set(mtype), MessageEncoding.Protobuf)


def part_path(path: Path, index: int) -> Path:
    """The index-th file of a rotated recording: run.mcap -> run-0003.mcap."""
    return path.with_name(f"{path.stem}-{index:04d}{path.suffix}")


def numbered_parts(path: str | Path) -> list[tuple[int, Path]]:
    """(index, file) of the numbered parts ``<stem>-NNNN<suffix>`` beside path, in order."""
    path = Path(path)
    pattern = re.compile(re.escape(path.stem) + r"-(\d{4,})" + re.escape(path.suffix) + "$")
    return sorted((int(m.group(1)), p) for p in path.parent.glob(f"{path.stem}-*{path.suffix}")
                  if (m := pattern.match(p.name)))


@dataclass
class _File:
    path: Path
    stream: BinaryIO
    writer: Writer
    schemas: dict[str, int] = field(default_factory=dict)
    channels: dict[str, int] = field(default_factory=dict)
    first_log_ns: int | None = None
    messages: int = 0


class McapRecorder:
    """Raw messages into MCAP, one channel per key; see the module doc for files and rotation."""

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        max_bytes: int | None = None,
        max_duration_s: float | None = None,
        compression: CompressionType = CompressionType.ZSTD,
        metadata: dict[str, dict[str, str]] | None = None,
        first_part: int = 0,
    ) -> None:
        """metadata: MCAP Metadata records (name -> string map) written into every file.
        first_part: the index of the first rotated file (a restarted recorder continues)."""
        if chunk_size < 1:
            raise ValueError("chunk_size must be >= 1")
        if max_bytes is not None and max_bytes < 1:
            raise ValueError("max_bytes must be >= 1")
        if max_duration_s is not None and not max_duration_s > 0:
            raise ValueError("max_duration_s must be > 0")
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.max_bytes = max_bytes
        self.max_duration_ns = None if max_duration_s is None else round(max_duration_s * 1e9)
        self.compression = compression
        self.metadata = {name: {k: str(v) for k, v in values.items()}
                         for name, values in (metadata or {}).items()}
        self.rotating = max_bytes is not None or max_duration_s is not None
        self.first_part = int(first_part)
        self.files: list[Path] = []     # every file started, in order
        self.messages = 0               # messages written, all files
        self.bytes = 0                  # payload bytes written, all files
        self._specs: dict[str, ChannelSpec] = {}        # bus keys
        self._extra_specs: dict[str, ChannelSpec] = {}  # other channels, as first given
        self._lock = threading.Lock()
        self._file: _File | None = None
        self._closed = False

    # ---- files ---------------------------------------------------------------------------

    def _open(self) -> _File:
        path = (part_path(self.path, self.first_part + len(self.files)) if self.rotating
                else self.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        stream = open(path, "wb")  # noqa: SIM115 - closed in _finish
        writer = Writer(stream, chunk_size=self.chunk_size, compression=self.compression)
        writer.start(profile=PROFILE, library=LIBRARY)
        for name, values in self.metadata.items():
            writer.add_metadata(name, values)
        self.files.append(path)
        return _File(path, stream, writer)

    def _finish(self, f: _File) -> None:
        try:
            f.writer.finish()
        finally:
            f.stream.close()

    def _needs_rotation(self, f: _File, log_time_ns: int) -> bool:
        if not self.rotating or f.messages == 0:
            return False
        if self.max_bytes is not None and f.stream.tell() >= self.max_bytes:
            return True
        return (self.max_duration_ns is not None and f.first_log_ns is not None
                and log_time_ns - f.first_log_ns >= self.max_duration_ns)

    def _channel(self, f: _File, topic: str, spec: ChannelSpec | None) -> int:
        channel_id = f.channels.get(topic)
        if channel_id is not None:
            return channel_id
        bus_key = spec is None
        if spec is None:
            spec = self._specs.get(topic)
            if spec is None:
                spec = self._specs[topic] = channel_spec(topic)
        schema_id = 0
        if spec.schema_name:
            schema_id = f.schemas.get(spec.schema_name, 0)
            if not schema_id:
                schema_id = f.writer.register_schema(spec.schema_name, spec.schema_encoding,
                                                     spec.schema_data)
                f.schemas[spec.schema_name] = schema_id
        metadata = {"key": topic} if bus_key else {}
        channel_id = f.writer.register_channel(topic, spec.message_encoding, schema_id, metadata)
        f.channels[topic] = channel_id
        return channel_id

    # ---- API -----------------------------------------------------------------------------

    def write(self, key: str, payload: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0,
              spec: ChannelSpec | None = None) -> None:
        """Append one message (payload stored as is). publish_time_ns defaults to the log time;
        sequence is stored modulo 2**32 (MCAP's field is 32 bits). A bus key's channel is
        channel_spec(key), with metadata {"key": key}; a channel that is not a bus key (the
        Foxglove channels of services.viz.scene) comes with its own `spec` (the first one
        given for a topic is kept) and no metadata."""
        data = bytes(payload)
        log_time_ns = int(log_time_ns)
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            if self._closed:
                raise ValueError("recorder is closed")
            f = self._file
            if f is not None and self._needs_rotation(f, log_time_ns):
                self._finish(f)
                self._file = f = None
            if f is None:
                self._file = f = self._open()
            if spec is not None:
                spec = self._extra_specs.setdefault(key, spec)
            channel_id = self._channel(f, key, spec)
            f.writer.add_message(channel_id, log_time_ns, data, publish,
                                 sequence=int(sequence) & 0xFFFFFFFF)
            if f.first_log_ns is None:
                f.first_log_ns = log_time_ns
            f.messages += 1
            self.messages += 1
            self.bytes += len(data)

    def close(self) -> None:
        """Finish the current file (a recording with no message leaves no file). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            f, self._file = self._file, None
            if f is not None:
                self._finish(f)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
