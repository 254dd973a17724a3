"""Replaying recordings: back onto Zenoh with their timing, or offline into a fresh estimator.

Online (`replay`): the recorded payload bytes are published unchanged on their keys (after
``--remap``), in log-time order, each at ``first kept log time + (log time - first) / rate``
of wall time from the start of the pass; ``--keys`` keeps the messages whose key intersects one
of the Zenoh key expressions; ``--start-offset S`` skips the first S seconds of the recording;
``--loop`` repeats until interrupted. Protobuf channels are published with the bus encoding
(``codec.ENCODING_PREFIX + schema name``) so the services' decoders accept them; raw channels
without one. Publishers use congestion control BLOCK, so nothing is dropped on a fast replay.
Services that drop stale messages (``max_age_s``) will drop replayed ones: the stamps are the
recorded ones.

Offline (`replay_offline`): the estimator inputs of a recording -- VelocityMeasurement (key
``.../uav-sim/velocity``), GpsFix (``.../uav-sim/gps``), VelocityCommand (``.../master/command``)
and Bearings (``.../vision/bearings``), each decoded with codec.Decoder (invalid payloads are
counted and dropped) -- are fed to a new EstimatorNode, as fast as it computes, in the order of
the lockstep TeleopSession and of the live estimator service:

- every input is ordered by its header stamp; inputs with equal stamps in the order of one
  lockstep tick: velocity, GPS, bearings (``on_frame``), then command (the control task runs
  after the camera in a tick); equal stamp and kind keep their order in the file;
- so before ``on_frame(T)`` every velocity / GPS sample stamped at or before T has been fed, in
  stamp order (the live service's rule), and a command stamped before T is already in effect;
- a Bearings message stamped at or before the previous image is skipped (as the live service).

Stamps become seconds with ``messages.seconds`` (``stamp_ns / 1e9``, correctly rounded),
exactly the lockstep runtime's ``t = now_ns / 1e9``, so a lockstep run recorded with
``messages.nanoseconds(t)`` replays to the same estimates bit for bit. The estimates go to a
new MCAP (McapRecorder): the AssistiveForce of every image on ``<vehicle>/estimator/force``
stamped with the image's stamp, and the FeatureMap on ``<vehicle>/estimator/map`` after
every image (``map_hz=None``) or at ``map_hz`` of recording time.

A truncated recording (recorder killed) is replayed as far as it could be read; the
`mcap_io.ReadReport` summary says how much that was. Nothing raises for a damaged file.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import run_state
from activeteleop.services.runtime.producers import ProducerConflictError
from activeteleop.tools.recording import mcap_io
from activeteleop.tools.recording.playback import PLAYING, PlaybackClock
from activeteleop.tools.recording.replay_foxglove import ServeError

_log = logging.getLogger(__name__)
NS = 1_000_000_000

#: Order within one stamp (one lockstep tick): sensors, camera, then the control task.
_PRIORITY = {"velocity": 0, "gps": 1, "bearings": 2, "command": 3}
_INPUT_TYPES = {
    pb.VelocityMeasurement: "velocity",
    pb.GpsFix: "gps",
    pb.Bearings: "bearings",
    pb.VelocityCommand: "command",
}


# ---- key filter and remapping ----------------------------------------------------------------

def parse_remap(items: Sequence[str] | None) -> list[tuple[str, str]]:
    """['FROM=TO', ...] -> [(FROM, TO), ...] (trailing '/' removed); ValueError if malformed."""
    out = []
    for item in items or ():
        src, sep, dst = item.partition("=")
        src, dst = src.strip().rstrip("/"), dst.strip().rstrip("/")
        if not sep or not src or not dst:
            raise ValueError(f"--remap wants FROM=TO (key prefixes), got {item!r}")
        out.append((src, dst))
    return out


def remap_key(key: str, remaps: Sequence[tuple[str, str]]) -> str:
    """key with its first matching prefix replaced (a prefix matches whole chunks only)."""
    for src, dst in remaps:
        if key == src:
            return dst
        if key.startswith(src + "/"):
            return dst + key[len(src):]
    return key


class KeyFilter:
    """Bus keys matching any of the Zenoh key expressions (every bus key if none); cached per
    key. A recording's channels that are no Zenoh key (the recorder's Foxglove channels,
    ``/tf``, ``/uav1/scene``, ...) never match: they were never on the bus."""

    def __init__(self, patterns: Sequence[str] | None,
                 exclude: Sequence[str] | None = None) -> None:
        import zenoh

        self._zenoh = zenoh
        self.patterns = [zenoh.KeyExpr(p) for p in patterns or ()]
        self.exclude = [zenoh.KeyExpr(p) for p in exclude or ()]
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        hit = self._cache.get(key)
        if hit is None:
            try:
                ke = self._zenoh.KeyExpr(key)
                hit = ((not self.patterns or any(p.intersects(ke) for p in self.patterns))
                       and not any(p.intersects(ke) for p in self.exclude))
            except Exception:  # not a valid key expression: cannot match
                hit = False
            self._cache[key] = hit
        return hit


# ---- reading ---------------------------------------------------------------------------------

def _selected(msgs: Iterator[mcap_io.RecordedMessage], keep: Callable[[str], bool],
              start_offset_s: float, on_read: Callable[[int], object] | None = None
              ) -> Iterator[mcap_io.RecordedMessage]:
    first: int | None = None
    skip_ns = round(max(0.0, start_offset_s) * NS)
    for m in msgs:
        if on_read is not None:
            on_read(1)
        if first is None:
            first = m.log_time_ns
        if m.log_time_ns - first < skip_ns or not keep(m.key):
            continue
        yield m


# ---- online ----------------------------------------------------------------------------------

@dataclass
class ReplayResult:
    published: int = 0
    passes: int = 0
    report: mcap_io.ReadReport = field(default_factory=mcap_io.ReadReport)


def replay_online(
    path: str | Path,
    *,
    rate: float = 1.0,
    loop: bool = False,
    patterns: Sequence[str] | None = None,
    exclude: Sequence[str] | None = None,
    start_offset_s: float = 0.0,
    remaps: Sequence[tuple[str, str]] = (),
    progress: bool = True,
    wait_s: float = 1.0,
    session=None,
    out=sys.stderr,
    foxglove_port: int | None = None,
    stop: threading.Event | None = None,
) -> ReplayResult:
    """Publish the recording onto Zenoh (see module doc); the session from the environment
    (zenoh_config.open_session) unless given. wait_s: before the first message, wait up to
    that long for a peer, then a little for its subscriptions to arrive; NoPeerError if none
    came (unless serving Foxglove; wait_s = 0 publishes without looking)."""
    import zenoh
    from tqdm import tqdm

    if not rate > 0:
        raise ValueError("rate must be > 0")
    files = mcap_io.recording_files(path)
    keep = KeyFilter(patterns, exclude)
    own = session is None
    if own:
        from activeteleop.services.runtime import zenoh_config

        session = zenoh_config.open_session(attach=True)
    publishers: dict[str, object] = {}
    claims: list[object] = []
    result = ReplayResult()
    me = secrets.token_hex(4)
    started_ns = time.time_ns()

    def publisher(key: str, schema_name: str):
        pub = publishers.get(key)
        if pub is None:
            claims.extend(_claim(session, key, me, started_ns))
            kwargs = {"congestion_control": zenoh.CongestionControl.BLOCK}
            if schema_name:
                kwargs["encoding"] = codec.ENCODING_PREFIX + schema_name
            pub = publishers[key] = session.declare_publisher(key, **kwargs)
        return pub

    cond = threading.Condition()
    served = None
    try:
        if not _wait_for_peer(session, wait_s) and foxglove_port is None:
            raise NoPeerError(run_state.NO_STACK)
        total = mcap_io.expected_count(files)
        clock = PlaybackClock(*(mcap_io.time_range(files) or (0, 0)), rate=rate)
        if foxglove_port is not None:
            from activeteleop.tools.recording.replay_foxglove import FoxglovePlayback

            served = FoxglovePlayback(clock, cond, files, port=foxglove_port)
            print(f"replay: Foxglove WebSocket server on ws://127.0.0.1:{served.port} "
                  "(its playback bar pauses, seeks and sets the speed)", file=out, flush=True)
        from_ns: int | None = None
        while True:
            report = mcap_io.ReadReport()
            bar = tqdm(total=total, unit="msg", desc="replay", file=out, disable=not progress,
                       leave=False)
            sought: int | None = None
            try:
                for m in _selected(mcap_io.iter_messages(files, report), keep, start_offset_s,
                                   bar.update):
                    if from_ns is not None:
                        if m.log_time_ns < from_ns:
                            continue
                        with cond:      # reading up to the seek took time: due from now on
                            if clock.status == PLAYING:
                                clock.start(time.monotonic(), m.log_time_ns)
                        from_ns = None
                    sought = _pace(clock, cond, m.log_time_ns, stop)
                    if sought is not None:
                        break
                    key = remap_key(m.key, remaps)
                    publisher(key, m.schema_name).put(m.payload)
                    if served is not None:
                        served.log(m)
                    result.published += 1
            finally:
                bar.close()
            if sought == _STOPPED:
                break
            if sought is not None:          # a seek: read again from there
                from_ns = sought
                continue
            result.passes += 1
            result.report = report
            if not report.complete:
                print(f"replay: recovered {report.summary()}", file=out)
            if report.messages == 0:
                break
            from_ns = None
            if loop:
                with cond:
                    clock.restart()
                continue
            if served is None:
                break
            with cond:
                clock.end(time.monotonic())
            served.broadcast_state()
            from_ns = _wait_for_seek(clock, cond, stop)
            if from_ns is None:
                break
        time.sleep(0.2)  # let the last messages leave before the session closes
    finally:
        if served is not None:
            served.stop()
        for declared in (*publishers.values(), *claims):
            with contextlib.suppress(Exception):
                declared.undeclare()
        if own:
            session.close()
    return result


#: What _pace returns when the replay was stopped.
_STOPPED = -1


def _pace(clock: PlaybackClock, cond: threading.Condition, log_ns: int,
          stop: threading.Event | None) -> int | None:
    """Wait until the message at log_ns is due: None then, a seek's target if one came first,
    _STOPPED if stop was set. Paused, waits until played, sought or stopped."""
    with cond:
        while True:
            if stop is not None and stop.is_set():
                return _STOPPED
            target = clock.take_seek()
            if target is not None:
                return target
            wait = clock.wait_s(log_ns, time.monotonic())
            if wait == 0.0:
                return None
            cond.wait(0.1 if wait is None else min(wait, 0.1))


def _wait_for_seek(clock: PlaybackClock, cond: threading.Condition,
                   stop: threading.Event | None) -> int | None:
    """At the end of a controlled replay: the target of the next seek (or of a play, which
    starts again), or None once stopped (SIGINT ends the wait too)."""
    with cond:
        while stop is None or not stop.is_set():
            target = clock.take_seek()
            if target is not None:
                return target
            cond.wait(0.1)
    return None


def _claim(session, key: str, instance: str, started_ns: int) -> list:
    """The replay's claim of a key it publishes (services/runtime/producers.py): [] for a key
    outside the key table or one any number may produce; ProducerConflictError when a live
    producer holds it (a replay into a running vehicle's id: remap it to a new one)."""
    from activeteleop.services.runtime import producers

    try:
        _, service, topic = keys.parse(key)
    except ValueError:
        return []
    if keys.source_policy(service, topic) == keys.ANY_SOURCE:
        return []
    mine = producers.Claim(key, "replay", instance, started_ns, "-", producers.host_chunk())
    return [producers.claim_producer(session, mine)]


class NoPeerError(RuntimeError):
    """Nothing on the bus to replay to (and no Foxglove server to serve)."""


def _wait_for_peer(session, wait_s: float) -> bool:
    """Up to wait_s for a peer (run_state.wait_for_peer), then up to 0.5 s more of that time
    for the routes to settle; whether one came (True without waiting when wait_s is 0)."""
    start = time.monotonic()
    if wait_s <= 0:
        return True
    if not run_state.wait_for_peer(session, wait_s):
        return False
    time.sleep(min(0.5, max(0.0, wait_s - (time.monotonic() - start))))
    return True


# ---- offline ---------------------------------------------------------------------------------

@dataclass
class OfflineResult:
    node: object                     # the EstimatorNode after the last input
    frames: int = 0
    inputs: dict[str, int] = field(default_factory=dict)
    skipped_frames: int = 0
    maps: int = 0
    drops: int = 0
    forces: list[np.ndarray] = field(default_factory=list)   # F_a per image, in order
    report: mcap_io.ReadReport = field(default_factory=mcap_io.ReadReport)
    out_files: list[Path] = field(default_factory=list)


def estimator_inputs(
    path: str | Path, report: mcap_io.ReadReport, *,
    patterns: Sequence[str] | None = None, start_offset_s: float = 0.0,
    counters: codec.DropCounters | None = None,
) -> list[tuple[int, str, str, object]]:
    """(stamp_ns, kind, key, message) of the estimator inputs, in feeding order."""
    counters = codec.DropCounters() if counters is None else counters
    decoders: dict[str, tuple[str, codec.Decoder] | None] = {}
    items = []
    msgs = mcap_io.iter_messages(path, report)
    for i, m in enumerate(_selected(msgs, KeyFilter(patterns), start_offset_s)):
        entry = decoders.get(m.key, ...)
        if entry is ...:
            entry = None
            try:
                mtype = codec.message_type_for_key(m.key)
            except ValueError:
                mtype = None
            if mtype in _INPUT_TYPES:
                entry = (_INPUT_TYPES[mtype], codec.Decoder(mtype, counters=counters))
            decoders[m.key] = entry
        if entry is None:
            continue
        kind, decode = entry
        msg = decode(m.payload, key=m.key)
        if msg is not None:
            items.append((msg.header.stamp_ns, _PRIORITY[kind], i, kind, m.key, msg))
    items.sort(key=lambda it: it[:3])
    return [(stamp, kind, key, msg) for stamp, _, _, kind, key, msg in items]


def replay_offline(
    path: str | Path,
    out_path: str | Path | None,
    *,
    config=None,
    map_hz: float | None = None,
    patterns: Sequence[str] | None = None,
    start_offset_s: float = 0.0,
    progress: bool = False,
    out=sys.stderr,
) -> OfflineResult:
    """Feed the recording into a fresh EstimatorNode(config) (see module doc) and write the
    estimates to out_path (None: write nothing)."""
    from tqdm import tqdm

    from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
    from activeteleop.services.estimator.service import feature_map_message
    from activeteleop.services.recorder.recorder import McapRecorder

    node = EstimatorNode(EstimatorConfig() if config is None else config)
    report = mcap_io.ReadReport()
    counters = codec.DropCounters()
    inputs = estimator_inputs(path, report, patterns=patterns, start_offset_s=start_offset_s,
                              counters=counters)
    result = OfflineResult(node=node, report=report)
    recorder = McapRecorder(out_path) if out_path is not None else None
    force_stamper = codec.HeaderStamper("estimator-replay")
    map_stamper = codec.HeaderStamper("estimator-replay")
    last_frame = -1
    next_map_ns: int | None = None
    try:
        for stamp, kind, key, msg in tqdm(inputs, unit="msg", desc="offline", file=out,
                                          disable=not progress, leave=False):
            t = messages.seconds(stamp)
            result.inputs[kind] = result.inputs.get(kind, 0) + 1
            if kind == "velocity":
                node.on_velocity(t, messages.vector(msg.velocity_mps))
            elif kind == "gps":
                node.on_gps(t, messages.vector(msg.position_m))
            elif kind == "command":
                node.on_command(t, messages.vector(msg.v_s_mps))
            else:
                if stamp <= last_frame:
                    result.skipped_frames += 1
                    continue
                last_frame = stamp
                ids, bearings = messages.bearings_arrays(msg)
                output = node.on_frame(t, ids, bearings)
                result.frames += 1
                result.forces.append(np.array(output.f_a, dtype=float))
                if recorder is None:
                    continue
                vehicle = _vehicle(key)
                force = messages.assistive_force(force_stamper.header(stamp), output.f_a,
                                                 output.j_bar, ids.size)
                recorder.write(keys.key(vehicle, "estimator", "force"),
                               codec.encode(force), stamp)
                if map_hz is None or next_map_ns is None or stamp >= next_map_ns:
                    if map_hz:
                        next_map_ns = stamp + round(NS / map_hz)
                    fmap = feature_map_message(node, map_stamper.header(stamp))
                    if fmap is not None:
                        recorder.write(keys.key(vehicle, "estimator", "map"),
                                       codec.encode(fmap), stamp)
                        result.maps += 1
    finally:
        if recorder is not None:
            recorder.close()
            result.out_files = list(recorder.files)
    result.drops = counters.count()
    return result


def _vehicle(key: str) -> str:
    try:
        return keys.parse(key)[0]
    except ValueError:
        return "uav1"


# ---- command line ----------------------------------------------------------------------------

def main(args) -> int:
    """`activeteleop replay` (arguments from cli.build_parser)."""
    progress = not args.quiet and sys.stderr.isatty()
    try:
        remaps = parse_remap(args.remap)
        mcap_io.recording_files(args.file)
    except (ValueError, FileNotFoundError) as exc:
        print(f"activeteleop replay: {exc}", file=sys.stderr)
        return 2
    try:
        if args.offline:
            if args.out is None:
                print("activeteleop replay: --offline needs --out EST.mcap", file=sys.stderr)
                return 2
            t0 = time.perf_counter()
            res = replay_offline(args.file, args.out,
                                 map_hz=args.map_hz, patterns=args.keys,
                                 start_offset_s=args.start_offset, progress=progress)
            dt = max(time.perf_counter() - t0, 1e-9)
            fed = sum(res.inputs.values())
            print(f"replay (offline): {fed} inputs {res.inputs}, {res.frames} frames, "
                  f"{res.maps} maps -> {args.out} ({fed / dt:.0f} inputs/s); "
                  f"{res.drops} dropped, {res.skipped_frames} frames skipped")
            report = res.report
        else:
            res = replay_online(args.file, rate=args.rate, loop=args.loop, patterns=args.keys,
                                start_offset_s=args.start_offset, remaps=remaps,
                                progress=progress, wait_s=args.wait,
                                foxglove_port=args.foxglove_port if args.foxglove else None)
            print(f"replay: published {res.published} messages in {res.passes} pass(es)")
            report = res.report
    except KeyboardInterrupt:
        print("replay: interrupted", file=sys.stderr)
        return 130
    except (ServeError, NoPeerError) as exc:
        print(f"activeteleop replay: {exc}", file=sys.stderr)
        return 1
    except ProducerConflictError as exc:
        print(f"activeteleop replay: {exc}; --remap it into a vehicle id of its own",
              file=sys.stderr)
        return 2
    print(f"read: {report.summary()}")
    if not report.complete:
        print(f"replay: the recording is truncated; replayed what was recovered "
              f"({report.messages} messages, {report.recovered_chunks} complete chunks)")
    return 0
