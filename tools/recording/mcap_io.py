"""Reading recordings back (files written by services.recorder.McapRecorder, or any MCAP file).

::

    report = ReadReport()
    for m in iter_messages("out/run.mcap", report):      # log-time order
        publish(m.key, m.payload)                          # the exact recorded bytes
    if not report.complete:
        print(report.summary())                            # what a truncated file gave back

A finished file is read through its index (mcap's seeking reader, log-time order). A file with
no valid summary or footer -- the recorder was killed -- is scanned from the start record by
record: every complete chunk whose CRC checks is kept, reading stops at the first incomplete
or damaged record, and `ReadReport` says how many messages and payload bytes were recovered,
from how many chunks, and where and why reading stopped; nothing is raised. The recovered
messages of such a file are sorted by log time in memory (stable, so equal times keep their
recorded order).

`recording_files(path)` lists the files of a (possibly rotated or restarted) recording: ``path``
itself and the next parts a restarted recorder wrote if it exists, else its parts
``<stem>-0000<suffix>``, ``<stem>-0001<suffix>``, ... in order;
`iter_messages` accepts one path or a sequence of paths (read one after the other).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from activeteleop.services.recorder.recorder import numbered_parts


@dataclass(frozen=True)
class RecordedMessage:
    key: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    schema_name: str        # '' for a schema-less (raw) channel
    message_encoding: str


@dataclass
class ReadReport:
    """What reading gave: totals over every file read, and whether each was complete."""

    files: list[str] = field(default_factory=list)
    messages: int = 0
    bytes: int = 0                      # payload bytes
    complete: bool = True               # every file finished properly (summary and footer)
    truncated: list[str] = field(default_factory=list)   # files read by recovery
    recovered_chunks: int = 0           # complete chunks read from truncated files
    stopped_at: dict[str, int] = field(default_factory=dict)   # file -> byte offset
    errors: dict[str, str] = field(default_factory=dict)       # file -> why reading stopped

    def summary(self) -> str:
        text = (f"{self.messages} messages ({self.bytes} payload bytes) "
                f"from {len(self.files)} file(s)")
        for path in self.truncated:
            text += (f"; {path} is truncated: read up to byte {self.stopped_at.get(path, 0)} "
                     f"({self.errors.get(path, 'unfinished')})")
        return text


MCAP_MAGIC = b"\x89MCAP0\r\n"


class NotMcapError(ValueError):
    """A path given as a recording that is a folder or a file of another kind."""


def require_mcap(path: Path) -> Path:
    """path, or NotMcapError saying why it is not an MCAP file. A file cut before its magic
    was whole (a recorder killed at its start: empty, or part of the magic) is a truncated
    recording, read as such."""
    if path.is_dir():
        raise NotMcapError(f"{path} is a folder, not an MCAP file")
    with open(path, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
    if not MCAP_MAGIC.startswith(head):
        raise NotMcapError(f"{path} is not an MCAP file (no MCAP magic at its start)")
    return path


def recording_files(path: str | Path) -> list[Path]:
    """The files of a recording, in order, each checked to be MCAP (NotMcapError): path itself
    and the next parts a restarted recorder wrote (``<stem>-0001<suffix>``, ...), or, when path
    does not exist, its numbered parts (a rotated recording's, from ``-0000``)."""
    path = Path(path)
    parts = numbered_parts(path)
    if path.exists():
        return [require_mcap(path)] + [require_mcap(p) for i, p in parts if i >= 1]
    if not parts:
        raise FileNotFoundError(f"no recording at {path} (nor {path.stem}-0000{path.suffix})")
    return [require_mcap(p) for _, p in parts]


def _is_finished(path: Path) -> bool:
    return _summary(path) is not None


def _message(schema: Schema | None, channel: Channel, msg: Message) -> RecordedMessage:
    return RecordedMessage(channel.topic, msg.data, msg.log_time, msg.publish_time,
                           msg.sequence, schema.name if schema is not None else "",
                           channel.message_encoding)


def _recover(path: Path, report: ReadReport) -> list[RecordedMessage]:
    """The messages of every complete chunk (and loose record) before the first bad one."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    out: list[RecordedMessage] = []
    error = "file ends before its footer"
    offset = 0

    def take(records) -> None:
        for r in records:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message):
                channel = channels.get(r.channel_id)
                if channel is None:
                    raise ValueError(f"message on unknown channel {r.channel_id}")
                out.append(_message(schemas.get(channel.schema_id), channel, r))

    with open(path, "rb") as fh:
        reader = StreamReader(fh, emit_chunks=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                    before = len(out)
                    try:
                        take(inner)
                    except Exception:
                        del out[before:]
                        raise
                    report.recovered_chunks += 1
                elif isinstance(record, DataEnd | Footer):
                    error = "summary section damaged"
                    offset = fh.tell()
                    break
                else:
                    take([record])
                offset = fh.tell()
        except Exception as exc:
            error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    out.sort(key=lambda m: m.log_time_ns)
    report.truncated.append(str(path))
    report.stopped_at[str(path)] = offset
    report.errors[str(path)] = error
    report.complete = False
    return out


def _iter_file(path: Path, report: ReadReport) -> Iterator[RecordedMessage]:
    report.files.append(str(path))
    if _is_finished(path):
        with open(path, "rb") as fh:
            for schema, channel, msg in make_reader(fh).iter_messages(log_time_order=True):
                report.messages += 1
                report.bytes += len(msg.data)
                yield _message(schema, channel, msg)
        return
    for m in _recover(path, report):
        report.messages += 1
        report.bytes += len(m.payload)
        yield m


def iter_messages(paths: str | Path | Sequence[str | Path],
                  report: ReadReport | None = None) -> Iterator[RecordedMessage]:
    """Every message of the file(s), each file in log-time order; totals go into report.

    A single path is resolved with `recording_files` (a rotated recording by its base name)."""
    report = ReadReport() if report is None else report
    files = (recording_files(paths) if isinstance(paths, str | Path)
             else [Path(p) for p in paths])
    for path in files:
        yield from _iter_file(path, report)


def read_messages(paths: str | Path | Sequence[str | Path]
                  ) -> tuple[list[RecordedMessage], ReadReport]:
    """All messages (iter_messages) and the report."""
    report = ReadReport()
    return list(iter_messages(paths, report)), report


def channel_schemas(path: str | Path) -> dict[str, tuple[str, str, bytes]]:
    """key -> (schema name, schema encoding, schema data) of a finished file's channels
    ('' , '', b'' for a schema-less channel)."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is None:
        raise ValueError(f"{path}: no summary (unfinished file?)")
    out = {}
    for channel in summary.channels.values():
        schema = summary.schemas.get(channel.schema_id)
        out[channel.topic] = ((schema.name, schema.encoding, schema.data) if schema
                              else ("", "", b""))
    return out


def _summary(path: Path):
    """A finished file's summary with statistics, or None (a truncated file)."""
    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:  # bad magic at the end, a footer cut short, ...
        return None
    return summary if summary is not None and summary.statistics is not None else None


def expected_count(files: Sequence[Path]) -> int | None:
    """Messages in the files by their statistics, or None when a file has none (truncated)."""
    total = 0
    for path in files:
        summary = _summary(path)
        if summary is None:
            return None
        total += summary.statistics.message_count
    return total


def topics(files: Sequence[Path]) -> set[str]:
    """The channel topics of the files: from the summary of a finished file, by reading
    through a truncated one."""
    out: set[str] = set()
    for path in files:
        summary = _summary(path)
        if summary is not None:
            out.update(c.topic for c in summary.channels.values())
        else:
            out.update(m.key for m in _recover(path, ReadReport()))
    return out


def time_range(files: Sequence[Path]) -> tuple[int, int] | None:
    """(first, last) log time of the files' messages, ns; None if they hold none. From the
    statistics of finished files, by reading through truncated ones."""
    spans = []
    for path in files:
        summary = _summary(path)
        if summary is not None:
            if summary.statistics.message_count:
                spans.append((summary.statistics.message_start_time,
                              summary.statistics.message_end_time))
        else:
            times = [m.log_time_ns for m in _recover(path, ReadReport())]
            if times:
                spans.append((min(times), max(times)))
    if not spans:
        return None
    return min(s for s, _ in spans), max(e for _, e in spans)
