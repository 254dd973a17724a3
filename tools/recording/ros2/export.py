"""`activeteleop export ros2 FILE.mcap --out BAG.mcap`: a flight as a ROS 2 bag.

The recording's bus messages (protobuf on bus keys, profile ``activeteleop``) are decoded and
validated (codec.Decoder; an invalid one is counted and left out), converted by
tools.ros2_messages.Ros2Converter and written as one MCAP file in rosbag2's layout: profile
``ros2``, ``ros2msg`` schemas (the message definitions of the chosen distribution, from rosbags'
typestore, which also serialises them to CDR), ``cdr`` messages, and on every channel the
``offered_qos_profiles`` and ``topic_type_hash`` that `ros2 bag play` reads (reliable, keep
last; /tf_static transient local, so late subscribers get it). Each message keeps its recorded
log time (the bag's receive time, what `ros2 bag play` paces by) and its bus header stamp.

The bag is written to ``BAG.mcap.part`` and renamed when complete: a failed export leaves no
half file. Bus messages of no ROS 2 counterpart (service status, bearings, GPS, the velocity
measurement) and the recorder's Foxglove channels are not exported; the summary says how many.
docs/ros2.md says how a ROS 2 user plays the bag.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from activeteleop.protocol import codec, keys
from activeteleop.services.runtime.package import installed_version
from activeteleop.tools.recording import mcap_io
from activeteleop.tools.recording.ros2.messages import Ros2Converter, frames_for

DISTROS = ("humble", "jazzy", "kilted")
DEFAULT_DISTRO = "jazzy"
PROFILE = "ros2"
_MAX_TIME = {"sec": 2147483647, "nsec": 4294967295}   # rmw's "infinite" duration
_NO_TIME = {"sec": 0, "nsec": 0}


def offered_qos(transient_local: bool = False) -> str:
    """The ``offered_qos_profiles`` of a channel, in rosbag2's YAML (JSON is YAML): one
    publisher, reliable, keep last 10, volatile or transient local, automatic liveliness. The
    numeric enum values (rmw_qos_*_policy_e) are read by every distribution."""
    profile = {"history": 1, "depth": 10, "reliability": 1,
               "durability": 1 if transient_local else 2, "deadline": _MAX_TIME,
               "lifespan": _MAX_TIME, "liveliness": 1,
               "liveliness_lease_duration": _MAX_TIME, "avoid_ros_namespace_conventions": False}
    return json.dumps([profile])


@dataclass
class ExportReport:
    """What an export read and wrote."""

    source_files: list[str] = field(default_factory=list)
    out: str = ""
    distro: str = DEFAULT_DISTRO
    vehicles: list[str] = field(default_factory=list)
    read: int = 0                                        # messages read from the recording
    exported: int = 0                                    # bus messages converted
    invalid: int = 0                                     # bus messages that did not decode
    not_exported: Counter = field(default_factory=Counter)  # key -> messages left out
    written: Counter = field(default_factory=Counter)       # ROS 2 topic -> messages
    types: dict[str, str] = field(default_factory=dict)     # ROS 2 topic -> type
    complete: bool = True                                # every source file was finished

    def as_dict(self) -> dict[str, Any]:
        return {"source": self.source_files, "out": self.out, "distro": self.distro,
                "vehicles": self.vehicles, "read": self.read, "exported": self.exported,
                "invalid": self.invalid, "complete": self.complete,
                "not_exported": dict(sorted(self.not_exported.items())),
                "topics": {t: {"type": self.types[t], "messages": n}
                           for t, n in sorted(self.written.items())}}

    def text(self) -> str:
        lines = [f"{self.out}: ROS 2 {self.distro} bag, {sum(self.written.values())} messages "
                 f"on {len(self.written)} topics from {self.exported} bus messages"]
        width = max((len(t) for t in self.written), default=10)
        lines += [f"  {t:<{width}}  {n:>7}  {self.types[t]}"
                  for t, n in sorted(self.written.items())]
        left_out = sum(self.not_exported.values())
        if left_out:
            lines.append(f"  not exported: {left_out} messages of {len(self.not_exported)} "
                         "channels without a ROS 2 counterpart")
        if self.invalid:
            lines.append(f"  invalid bus messages left out: {self.invalid}")
        if not self.complete:
            lines.append("  the recording is truncated: exported what it held")
        return "\n".join(lines)


def _typestore(distro: str):
    from rosbags.typesys import Stores, get_typestore

    if distro not in DISTROS:
        raise ValueError(f"distro must be one of {', '.join(DISTROS)}, got {distro!r}")
    return get_typestore(Stores[f"ROS2_{distro.upper()}"])


def _bus_vehicles(topics: set[str]) -> list[str]:
    vehicles = set()
    for topic in topics:
        try:
            vehicles.add(keys.parse(topic)[0])
        except ValueError:
            continue            # the recorder's Foxglove channels, foreign topics
    return sorted(vehicles)


class _Bag:
    """A ROS 2 MCAP bag being written: schemas and channels registered at first use."""

    def __init__(self, stream, typestore, library: str) -> None:
        self.typestore = typestore
        self.writer = Writer(stream, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library=library)
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.sequence: Counter = Counter()

    def channel(self, topic: str, msgtype: str) -> int:
        cid = self.channels.get(topic)
        if cid is not None:
            return cid
        sid = self.schemas.get(msgtype)
        if sid is None:
            msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            sid = self.schemas[msgtype] = self.writer.register_schema(
                name=msgtype, encoding="ros2msg", data=msgdef.encode())
        cid = self.channels[topic] = self.writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=sid,
            metadata={"offered_qos_profiles": offered_qos(topic.endswith("/tf_static")),
                      "topic_type_hash": self.typestore.hash_rihs01(msgtype)})
        return cid

    def write(self, topic: str, msgtype: str, message: Any, log_time_ns: int,
              publish_time_ns: int) -> None:
        cid = self.channel(topic, msgtype)
        data = self.typestore.serialize_cdr(message, msgtype)
        self.sequence[cid] += 1
        self.writer.add_message(channel_id=cid, log_time=log_time_ns, data=bytes(data),
                                publish_time=publish_time_ns, sequence=self.sequence[cid])


def export_ros2(source: str | Path, out: str | Path, *, distro: str = DEFAULT_DISTRO,
                images: str = "raw", jpeg_quality: int = 90, progress: bool = True,
                stream=sys.stderr) -> ExportReport:
    """Write the ROS 2 bag of the recording at source to out (see the module doc).

    FileNotFoundError or mcap_io.NotMcapError for a source that is not a recording, ValueError
    for a bad option or an out path that is the source or a folder; nothing is written then."""
    from tqdm import tqdm

    files = mcap_io.recording_files(source)
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"{out} is a folder; give the bag's file name (BAG.mcap)")
    if any(out.resolve() == f.resolve() for f in files):
        raise ValueError(f"{out} is the recording itself; give another file name")
    typestore = _typestore(distro)
    vehicles = _bus_vehicles(mcap_io.topics(files))
    converters = {v: Ros2Converter(typestore, v, frames_for(v, len(vehicles) > 1),
                                   images=images, jpeg_quality=jpeg_quality) for v in vehicles}
    report = ExportReport(source_files=[str(f) for f in files], out=str(out), distro=distro,
                          vehicles=vehicles)
    drops = codec.DropCounters()
    decoders: dict[str, tuple[Ros2Converter, codec.Decoder] | None] = {}
    out.parent.mkdir(parents=True, exist_ok=True)
    part = out.with_name(out.name + ".part")
    read = mcap_io.ReadReport()
    try:
        with open(part, "wb") as fh:
            bag = _Bag(fh, typestore, f"activeteleop {installed_version()} export ros2")
            bag.writer.add_metadata("activeteleop.export", {
                "source": ", ".join(f.name for f in files), "distro": distro,
                "version": installed_version(), "images": images})
            with tqdm(total=mcap_io.expected_count(files), unit="msg", desc="export ros2",
                      file=stream, disable=not progress, leave=False) as bar:
                for m in mcap_io.iter_messages(files, read):
                    bar.update()
                    entry = decoders.get(m.key, ...)
                    if entry is ...:
                        entry = decoders[m.key] = _decoder_for(m.key, converters, drops)
                    if entry is None:
                        report.not_exported[m.key] += 1
                        continue
                    converter, decoder = entry
                    msg = decoder(m.payload, key=m.key)
                    if msg is None:
                        continue
                    report.exported += 1
                    for r in converter.on_message(msg):
                        bag.write(r.topic, r.msgtype, r.message, m.log_time_ns,
                                  m.publish_time_ns)
                        report.written[r.topic] += 1
                        report.types[r.topic] = r.msgtype
            bag.writer.finish()
        part.replace(out)
    finally:
        part.unlink(missing_ok=True)
    report.read = read.messages
    report.invalid = drops.count()
    report.complete = read.complete
    return report


def _decoder_for(key: str, converters: dict[str, Ros2Converter], drops: codec.DropCounters
                 ) -> tuple[Ros2Converter, codec.Decoder] | None:
    try:
        vehicle = keys.parse(key)[0]
        message_type = codec.message_type_for_key(key)
    except ValueError:
        return None
    converter = converters.get(vehicle)
    if converter is None or not converter.converts(message_type):
        return None
    return converter, codec.Decoder(message_type, counters=drops, allow_unknown_fields=True)


def main(args) -> int:
    try:
        report = export_ros2(args.file, args.out, distro=args.distro, images=args.images,
                             jpeg_quality=args.jpeg_quality, progress=not args.quiet)
    except (FileNotFoundError, ValueError) as exc:      # mcap_io.NotMcapError among them
        print(f"activeteleop export: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:                              # cannot write there: disk, rights
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"activeteleop export: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    print(json.dumps(report.as_dict(), indent=2) if args.json else report.text())
    return 0
