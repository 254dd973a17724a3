"""Benchmark of the MCAP recorder: does it keep up with the whole bus, and how fast is replay.

Issue 4, item 5: the recorder keeps up with the camera at 30 Hz 640 x 480 raw plus all other
keys with under 1 % of messages lost (counted), and offline replay speed in messages per second.

Processes on 127.0.0.1, one Zenoh peer session each, joined as the launcher joins a stack
(this process listens on a free loopback port, the others get ``ACTIVETELEOP_ZENOH_CONNECT``
and mesh by gossip):

- the real recorder, ``python -m activeteleop record --out TMP/bench.mcap``, unchanged, started
  first; this process waits for its liveliness token;
- publisher processes (``python -m activeteleop.tools.bench.recorder --publish ...``), one per
  service as in the stack (uav-sim, vision, estimator, master; ``one_process=True``: a single
  one). Each waits until every one of its keys matches the recorder's subscriber, says so, and
  on "go" (all at once) publishes for `duration_s` the bus traffic of its service on the real
  keys (``keys.key(VEHICLE, service, topic)``): every message built with ``protocol.messages``,
  validated and serialised by ``codec.encode`` through ``zenoh_node.Publisher`` (the services'
  publisher: congestion control DROP, priority DATA, Zenoh's defaults), each key with its own
  HeaderStamper, so header.seq counts that key's messages from 0. Rates: RATES (a 640 x 480
  rgb8 CameraImage at 30 Hz with changing pixels: a smooth texture that moves 3 px a frame
  plus per-frame sensor noise of 3 bits, so zstd gains little, as on a real raw camera). Every
  key runs on its own deadlines; a key late by one period publishes once more at once, a key
  more than two periods behind drops the missed deadlines (about as uav-sim's GPS and camera
  deadlines do), so the achieved rate says whether the publisher itself kept up.
  Each reports how many messages it put per key.

Then the recorder gets SIGINT and finishes the file. Losses: the recording is read back
(tools.mcap_io), each payload decoded (codec.Decoder) and its header.seq compared with the
published count: recorded = distinct seq numbers seen, lost = published - recorded; also
duplicates, runs of missing seq numbers (gaps) and the longest. Channels in the file that the
publishers did not put (the recorder's own status, the Foxglove channels it derives) are listed
apart. Also: bus payload MB/s, file size and compression ratio (payload bytes of every channel
in the file / file bytes), the recorder's CPU (utime + stime from /proc/<pid>/stat) while the
publishers ran and for finishing after SIGINT, its peak RSS, and the publishers' achieved
rate and lateness per key.

Offline replay: ``tools.replay.replay_offline`` of the recording (estimator inputs: bearings,
velocity, GPS, command; the estimates are written to a second MCAP, as ``activeteleop replay
--offline`` does): input messages per second, end to end (reading the file included), and the
raw read speed of ``mcap_io.iter_messages`` over the whole file (messages/s, payload MB/s).
The file is read from the page cache (it was just written). Printed, never asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from google.protobuf.message import Message

from activeteleop.protocol import keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.bench.latency import bearings_of, scene
from activeteleop.tools.bench.rows import write_rows

VEHICLE = "uav1"
DURATION_S = 10.0
WIDTH, HEIGHT = 640, 480
#: "service/topic" -> Hz: the stack's traffic (uav-sim publishes state and velocity every
#: 200 Hz tick; master/state at the device's 1 kHz, the heaviest case: the live master's
#: default is every 20th tick).
RATES: dict[str, float] = {
    "uav-sim/camera/image": 30.0,
    "uav-sim/camera/calibration": 30.0,
    "uav-sim/state": 200.0,
    "uav-sim/velocity": 200.0,
    "uav-sim/gps": 10.0,
    "uav-sim/truth": 1.0,
    "vision/bearings": 30.0,
    "estimator/force": 30.0,
    "estimator/map": 2.0,
    "master/command": 200.0,
    "master/state": 1000.0,
}
IMAGE = "uav-sim/camera/image"
BEARINGS_FEATURES = 25
MAP_FEATURES = 225
TARGET_LOST_PCT = 1.0
STARTUP_TIMEOUT_S = 30.0
FINISH_TIMEOUT_S = 120.0
SPEED_MPS = 1.0
ALTITUDE_M = 32.0
_CLK_TCK = os.sysconf("SC_CLK_TCK")


def split_spec(spec: str) -> tuple[str, str]:
    """'uav-sim/camera/image' -> ('uav-sim', 'camera/image')."""
    service, sep, topic = spec.partition("/")
    if not sep or not topic:
        raise ValueError(f"a key spec is service/topic, got {spec!r}")
    return service, topic


def spec_key(spec: str, vehicle: str = VEHICLE) -> str:
    """The bus key of a 'service/topic' spec."""
    return keys.key(vehicle, *split_spec(spec))


# ---- counting losses (pure) ------------------------------------------------------------------

@dataclass(frozen=True)
class LossCount:
    """One key: `published` messages numbered 0..published-1 against the seq numbers recorded."""

    published: int
    recorded: int          # distinct seq numbers in [0, published) seen
    lost: int              # published - recorded
    lost_pct: float
    duplicates: int        # seq numbers seen more than once (extra copies)
    out_of_range: int      # seq numbers outside [0, published)
    out_of_order: int      # seq numbers smaller than one seen before them (not duplicates)
    gaps: int              # runs of consecutive missing seq numbers
    max_gap: int           # the longest run
    first_missing: tuple[int, ...]   # the first few missing seq numbers


def count_losses(published: int, seqs: Iterable[int], show: int = 10) -> LossCount:
    """Compare the seq numbers recorded for a key (any order) with the count published."""
    if published < 0:
        raise ValueError("published must be >= 0")
    present = np.zeros(published, dtype=bool)
    duplicates = out_of_range = out_of_order = 0
    highest = -1
    for s in seqs:
        s = int(s)
        if not 0 <= s < published:
            out_of_range += 1
            continue
        if present[s]:
            duplicates += 1
            continue
        if s < highest:
            out_of_order += 1
        highest = max(highest, s)
        present[s] = True
    recorded = int(present.sum())
    missing = np.flatnonzero(~present)
    if missing.size:
        starts = np.flatnonzero(np.diff(missing, prepend=-2) != 1)   # first of each run
        runs = np.diff(np.append(starts, missing.size))
        gaps, max_gap = int(starts.size), int(runs.max())
    else:
        gaps = max_gap = 0
    lost = published - recorded
    return LossCount(
        published=published, recorded=recorded, lost=lost,
        lost_pct=100.0 * lost / published if published else 0.0, duplicates=duplicates,
        out_of_range=out_of_range, out_of_order=out_of_order, gaps=gaps, max_gap=max_gap,
        first_missing=tuple(int(m) for m in missing[:show]),
    )


# ---- the traffic -----------------------------------------------------------------------------

class Traffic:
    """Builds the message of each key at time t (s since the start): a UAV flying east at
    SPEED_MPS, its downward camera over a grid of points, an image that moves with it."""

    def __init__(self, width: int = WIDTH, height: int = HEIGHT, seed: int = 0) -> None:
        from scipy.ndimage import zoom

        rng = np.random.default_rng(seed)
        self.width, self.height = width, height
        coarse = rng.uniform(0.0, 1.0, (height // 16 + 2, width // 16 + 2, 3))
        smooth = zoom(coarse, (16, 16, 1), order=1)[:height, :width]
        yy, xx = np.mgrid[0:height, 0:width]
        gradient = (0.5 * xx / width + 0.5 * yy / height)[:, :, None]
        self.base = np.clip(160.0 * smooth + 80.0 * gradient, 0, 240).astype(np.uint8)
        self.noise = rng.integers(0, 8, (8, height, width, 3), dtype=np.uint8)   # sensor noise
        self.points = scene(BEARINGS_FEATURES, seed)
        self.ids = np.arange(BEARINGS_FEATURES)
        self.map_ids = np.arange(MAP_FEATURES)
        self.map_points = scene(MAP_FEATURES, seed + 1)
        self.map_cov = np.tile(np.diag([0.5, 0.5, 2.0]), (MAP_FEATURES, 1, 1))
        self.frame = 0

    def position(self, t: float) -> np.ndarray:
        return np.array([SPEED_MPS * t - 5.0, 0.0, ALTITUDE_M])

    def image(self) -> np.ndarray:
        """The next frame: the texture shifted 3 px further plus one of the noise frames."""
        shifted = np.roll(self.base, -3 * self.frame, axis=1)
        pixels = shifted + self.noise[self.frame % len(self.noise)]
        self.frame += 1
        return pixels

    def message(self, spec: str, header: pb.Header, t: float) -> Message:
        v = np.array([SPEED_MPS, 0.0, 0.0])
        p = self.position(t)
        if spec == "uav-sim/camera/image":
            return messages.camera_image(header, self.image(), "rgb8")
        if spec == "uav-sim/camera/calibration":
            f = 0.8 * self.width
            return messages.camera_calibration(header, self.width, self.height, f, f,
                                               self.width / 2, self.height / 2,
                                               [0.01, -0.002, 0.0, 0.0, 0.0])
        if spec == "uav-sim/state":
            return messages.uav_state(header, p[:2], v[:2], ALTITUDE_M, hovering=False)
        if spec == "uav-sim/velocity":
            return messages.velocity_measurement(header, v, 0.01)
        if spec == "uav-sim/gps":
            return messages.gps_fix(header, p, 0.25)
        if spec == "uav-sim/truth":
            return messages.feature_truth(header, self.map_ids, self.map_points)
        if spec == "vision/bearings":
            return messages.bearings(header, self.ids, bearings_of(self.points, p),
                                     image_seq=header.seq)
        if spec == "estimator/force":
            return messages.assistive_force(header, [0.2, -0.1], [0.05, 0.01],
                                            BEARINGS_FEATURES)
        if spec == "estimator/map":
            n = MAP_FEATURES
            return messages.feature_map(header, self.map_ids, self.map_points, self.map_cov,
                                        self.map_ids % 3 != 0, np.full(n, 1 / 30.0),
                                        np.full(n, 1e-4), 3, 1)
        if spec == "master/command":
            return messages.velocity_command(header, v[:2])
        if spec == "master/state":
            x = np.full(6, 0.01 * np.sin(t))
            return messages.master_state(header, x, np.zeros(6), x, np.zeros(6),
                                         feedback_enabled=True, force_fresh=True)
        raise ValueError(f"no traffic for {spec!r}")


# ---- the publisher process -------------------------------------------------------------------

def publish(session, rates: Mapping[str, float], duration_s: float, width: int = WIDTH,
            height: int = HEIGHT, vehicle: str = VEHICLE,
            on_start=None) -> dict:
    """Publish the traffic of `rates` for duration_s on `session` (see module doc); returns
    {"duration_s", "cpu_s", "keys": {key: {spec, rate_hz, published, bytes, refused,
    late_p99_ms, late_max_ms, skipped}}}."""
    from activeteleop.services.runtime.zenoh_node import Publisher

    traffic = Traffic(width, height)
    specs = list(rates)
    pubs = [Publisher(session, spec_key(s, vehicle), split_spec(s)[0]) for s in specs]
    periods = [round(1e9 / rates[s]) for s in specs]
    late: list[list[int]] = [[] for _ in specs]
    skipped = [0] * len(specs)
    sizes = [0] * len(specs)
    if on_start is not None:
        on_start()
    cpu0 = time.process_time()
    t0 = time.monotonic_ns()
    end = t0 + round(duration_s * 1e9)
    due = [t0] * len(specs)
    while True:
        now = time.monotonic_ns()
        if now >= end:
            break
        for i, pub in enumerate(pubs):
            if now < due[i]:
                continue
            stamp = time.time_ns()
            msg = traffic.message(specs[i], pub.header(stamp), (now - t0) * 1e-9)
            if not pub.put(msg):
                raise RuntimeError(f"{pub.key}: the message failed validation")
            sizes[i] += msg.ByteSize()
            late[i].append(now - due[i])
            due[i] += periods[i]
            if now - due[i] > periods[i]:   # more than two periods behind: drop the missed
                skipped[i] += (now - due[i]) // periods[i]
                due[i] = now
        now = time.monotonic_ns()
        delay = min(min(due), end) - now
        if delay > 0:
            time.sleep(delay * 1e-9)
    elapsed = (time.monotonic_ns() - t0) * 1e-9
    cpu = time.process_time() - cpu0
    out: dict = {"duration_s": elapsed, "cpu_s": cpu, "keys": {}}
    for i, (spec, pub) in enumerate(zip(specs, pubs, strict=True)):
        lat = np.asarray(late[i], dtype=np.float64) * 1e-6
        out["keys"][pub.key] = {
            "spec": spec, "rate_hz": rates[spec], "published": pub.sent, "bytes": sizes[i],
            "refused": pub.refused, "skipped": int(skipped[i]),
            "late_p99_ms": float(np.percentile(lat, 99)) if lat.size else 0.0,
            "late_max_ms": float(lat.max()) if lat.size else 0.0,
        }
    for pub in pubs:
        pub.undeclare()
    return out


def _emit(event: str, **fields) -> None:
    print(json.dumps({"event": event, **fields}), flush=True)


def wait_matching(session, key_list: Iterable[str], timeout_s: float = STARTUP_TIMEOUT_S) -> None:
    """Block until a subscriber matches every key (probe publishers); RuntimeError on time-out."""
    probes = [session.declare_publisher(k) for k in key_list]
    try:
        deadline = time.monotonic() + timeout_s
        while not all(p.matching_status.matching for p in probes):
            if time.monotonic() > deadline:
                raise RuntimeError(f"no subscriber for the keys after {timeout_s:.0f} s")
            time.sleep(0.05)
    finally:
        for p in probes:
            with contextlib.suppress(Exception):
                p.undeclare()


def publisher_main(out: str, duration_s: float, width: int, height: int,
                   rates: Mapping[str, float]) -> int:
    """A publisher process: join the session from the environment, wait for the recorder's
    subscriber, say "ready", wait for "go" on stdin, publish, write the counts to `out` (JSON);
    events on stdout (JSON lines)."""
    from activeteleop.services.runtime import zenoh_config

    session = zenoh_config.open_session()
    try:
        vehicle = os.environ.get(zenoh_config.ENV_VEHICLE) or VEHICLE
        wait_matching(session, [spec_key(s, vehicle) for s in rates])
        _emit("ready")
        if sys.stdin.readline().strip() != "go":
            return 1
        result = publish(session, rates, duration_s, width, height, vehicle,
                         on_start=lambda: _emit("publishing"))
        Path(out).write_text(json.dumps(result))
        _emit("done")
        time.sleep(1.0)   # let the last samples leave before the session closes
    finally:
        session.close()
    return 0


def publisher_groups(rates: Mapping[str, float], one_process: bool = False
                     ) -> dict[str, dict[str, float]]:
    """The publisher processes: name -> its rates; one per service, as in the stack, or one."""
    if one_process:
        return {"all": dict(rates)}
    groups: dict[str, dict[str, float]] = {}
    for spec, hz in rates.items():
        groups.setdefault(split_spec(spec)[0], {})[spec] = hz
    return groups


# ---- this process ----------------------------------------------------------------------------

def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (all its threads), s, from /proc/<pid>/stat (also a zombie)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK


def peak_rss_mb(pid: int) -> float | None:
    """VmHWM of a live process in MB (None once it has exited)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _lines(index: int, stream, out: queue.Queue) -> None:
    for line in stream:
        out.put((index, line))
    out.put((index, None))


def _wait_event(events: queue.Queue, name: str, n: int, procs: list[subprocess.Popen],
                timeout_s: float, tick=None) -> None:
    """Block until each of the n publishers (indices 0..n-1) has said `name`."""
    said: set[int] = set()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            index, line = events.get(timeout=0.2)
        except queue.Empty:
            index, line = -1, ""
        if tick is not None:
            tick()
        if line is None:
            raise RuntimeError(f"publisher {index} exited before {name!r}")
        if line:
            with contextlib.suppress(ValueError, AttributeError):
                if json.loads(line).get("event") == name:
                    said.add(index)
        if len(said) == n:
            return
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{p.args} exited with {p.returncode}")
    raise RuntimeError(f"no {name!r} from {n - len(said)} publisher(s) after {timeout_s:.0f} s")


def _finish_recorder(proc: subprocess.Popen, timeout_s: float) -> tuple[float, float, float]:
    """SIGINT, wait for the exit without reaping, then reap: (finish s, total CPU s, peak RSS)."""
    t0 = time.monotonic()
    rss = peak_rss_mb(proc.pid) or 0.0
    os.kill(proc.pid, signal.SIGINT)
    deadline = t0 + timeout_s
    while os.waitid(os.P_PID, proc.pid, os.WEXITED | os.WNOWAIT | os.WNOHANG) is None:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the recorder did not finish within {timeout_s:.0f} s")
        rss = max(rss, peak_rss_mb(proc.pid) or 0.0)
        time.sleep(0.02)
    finish = time.monotonic() - t0
    cpu = cpu_seconds(proc.pid)  # a zombie's stat still holds its times
    proc.wait()
    return finish, cpu, rss


def _say(text: str) -> None:
    print(f"bench recorder: {text}", file=sys.stderr, flush=True)


def record_run(workdir: Path, duration_s: float, width: int, height: int,
               rates: Mapping[str, float], progress: bool,
               recorder_args: Sequence[str] = (), one_process: bool = False) -> dict:
    """Recorder + publisher processes; returns the measurements of the recording phase.
    recorder_args: more arguments of `activeteleop record`; one_process: one publisher process
    for every key instead of one per service."""
    import zenoh
    from tqdm import tqdm

    from activeteleop.services.runtime import zenoh_config
    from activeteleop.tools.bench.latency import child_env, listen_endpoint, stop, wait_alive

    endpoint = listen_endpoint()
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    mcap_path = workdir / "bench.mcap"
    env = child_env(endpoint, VEHICLE)
    groups = publisher_groups(rates, one_process)
    counts = [workdir / f"published-{name}.json" for name in groups]
    procs: list[subprocess.Popen] = []
    try:
        _say(f"starting the recorder ({mcap_path})")
        recorder = subprocess.Popen(
            [sys.executable, "-m", "activeteleop", "record", "--out", str(mcap_path),
             "--duration", str(duration_s + FINISH_TIMEOUT_S + 2 * STARTUP_TIMEOUT_S),
             *recorder_args],
            env=env, stdout=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(recorder)
        wait_alive(session, VEHICLE, ("recorder",), procs)
        _say(f"recorder ready; starting {len(groups)} publisher process(es): "
             f"{', '.join(groups)}")
        events: queue.Queue = queue.Queue()
        publishers = []
        for i, (group, out) in enumerate(zip(groups.values(), counts, strict=True)):
            p = subprocess.Popen(
                [sys.executable, "-m", "activeteleop.tools.bench.recorder", "--publish",
                 str(out), "--duration", str(duration_s), "--width", str(width),
                 "--height", str(height), "--rates", json.dumps(group)],
                env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                start_new_session=True)
            procs.append(p)
            publishers.append(p)
            threading.Thread(target=_lines, args=(i, p.stdout, events), daemon=True).start()
        _wait_event(events, "ready", len(publishers), procs, STARTUP_TIMEOUT_S + 10.0)
        time.sleep(0.3)   # every publisher matched the recorder; let the mesh settle
        for p in publishers:
            p.stdin.write("go\n")
            p.stdin.flush()
        _wait_event(events, "publishing", len(publishers), procs, 10.0)
        t0, cpu0 = time.monotonic(), cpu_seconds(recorder.pid)
        _say(f"publishing for {duration_s:g} s")
        bar = tqdm(total=round(duration_s), unit="s", desc="publishing", file=sys.stderr,
                   disable=not progress, leave=False)

        def tick() -> None:
            bar.update(min(round(time.monotonic() - t0), bar.total) - bar.n)

        try:
            _wait_event(events, "done", len(publishers), procs, duration_s + 30.0, tick)
        finally:
            bar.close()
        t1, cpu1 = time.monotonic(), cpu_seconds(recorder.pid)
        for p in publishers:
            if p.wait(timeout=20.0) != 0:
                raise RuntimeError(f"a publisher exited with {p.returncode}")
        _say("publishers done; stopping the recorder (SIGINT)")
        finish_s, cpu_total, rss = _finish_recorder(recorder, FINISH_TIMEOUT_S)
        recorder_out = recorder.stdout.read() if recorder.stdout else ""
        if recorder.returncode != 0:
            raise RuntimeError(f"the recorder exited with {recorder.returncode}")
    finally:
        for p in reversed(procs):
            stop(p)
            for stream in (p.stdin, p.stdout):
                if stream is not None:
                    with contextlib.suppress(OSError):
                        stream.close()
        session.close()
    published: dict = {"keys": {}, "cpu_s": 0.0, "processes": list(groups)}
    for out in counts:
        part = json.loads(out.read_text())
        for entry in part["keys"].values():
            entry["duration_s"] = part["duration_s"]
        published["keys"].update(part["keys"])
        published["cpu_s"] += part["cpu_s"]
    published["duration_s"] = max(e["duration_s"] for e in published["keys"].values())
    return {
        "mcap": recorded_path(recorder_out, mcap_path),
        "published": published,
        "recorder_cpu_pct": 100.0 * (cpu1 - cpu0) / max(t1 - t0, 1e-9),
        "recorder_cpu_s": cpu_total,
        "recorder_finish_cpu_s": cpu_total - cpu1,
        "recorder_finish_s": finish_s,
        "recorder_peak_rss_mb": rss,
        "recorder_stdout": recorder_out.strip(),
    }


def recorded_path(recorder_stdout: str, asked: Path) -> Path:
    """The file the recorder says it wrote ("recorder: ... -> FILE"; it never overwrites, so
    it may have chosen another name), else the one asked for (also for a rotated recording,
    which mcap_io reads by its base name)."""
    for line in recorder_stdout.splitlines():
        if line.startswith("recorder:") and " -> " in line:
            files = [f.strip() for f in line.rsplit(" -> ", 1)[1].split(", ")]
            if len(files) == 1 and Path(files[0]).is_file():
                return Path(files[0])
    return asked


def recorded_seqs(path: Path) -> tuple[dict[str, list[int]], dict[str, int], dict[str, int]]:
    """key -> header.seq of every recorded message (file order); key -> undecodable count;
    key -> messages of keys without a bus type (none expected)."""
    from activeteleop.protocol import codec
    from activeteleop.tools.recording import mcap_io

    seqs: dict[str, list[int]] = {}
    corrupt: dict[str, int] = {}
    untyped: dict[str, int] = {}
    decoders: dict[str, codec.Decoder | None] = {}
    counters = codec.DropCounters()
    for m in mcap_io.iter_messages(path):
        decode = decoders.get(m.key, ...)
        if decode is ...:
            try:
                decode = codec.decoder_for_key(m.key, counters)
            except ValueError:
                decode = None
            decoders[m.key] = decode
        if decode is None:
            untyped[m.key] = untyped.get(m.key, 0) + 1
            continue
        msg = decode(m.payload, key=m.key)
        if msg is None:
            corrupt[m.key] = corrupt.get(m.key, 0) + 1
            continue
        seqs.setdefault(m.key, []).append(msg.header.seq)
    return seqs, corrupt, untyped


def read_speed(path: Path) -> dict[str, float]:
    """mcap_io.iter_messages over the whole recording: messages, payload bytes, seconds."""
    from activeteleop.tools.recording import mcap_io

    report = mcap_io.ReadReport()
    t0 = time.perf_counter()
    for _ in mcap_io.iter_messages(path, report):
        pass
    dt = max(time.perf_counter() - t0, 1e-9)
    return {"read_messages": report.messages, "read_payload_bytes": report.bytes, "read_s": dt,
            "read_messages_per_s": report.messages / dt,
            "read_mb_per_s": report.bytes / dt / 1e6, "read_complete": report.complete}


def replay_speed(path: Path, workdir: Path) -> dict[str, float]:
    """replay_offline of the recording (estimates into workdir/estimates.mcap): inputs/s."""
    from activeteleop.tools.recording import mcap_io
    from activeteleop.tools.recording.replay import estimator_inputs, replay_offline

    t0 = time.perf_counter()
    res = replay_offline(path, workdir / "estimates.mcap")
    dt = max(time.perf_counter() - t0, 1e-9)
    t1 = time.perf_counter()
    estimator_inputs(path, mcap_io.ReadReport())
    read_s = time.perf_counter() - t1
    fed = sum(res.inputs.values())
    return {"replay_inputs": fed, "replay_frames": res.frames, "replay_s": dt,
            "replay_inputs_per_s": fed / dt, "replay_frames_per_s": res.frames / dt,
            "replay_read_decode_s": read_s,
            "replay_estimator_inputs_per_s": fed / max(dt - read_s, 1e-9),
            "replay_drops": res.drops,
            "replay_inputs_by_kind": dict(res.inputs)}


def analyse(run: dict, workdir: Path) -> list[dict]:
    """The rows: one per published key, then the total with the run's figures."""
    path: Path = run["mcap"]
    published = run["published"]
    seqs, corrupt, untyped = recorded_seqs(path)
    duration = published["duration_s"]
    rows: list[dict] = []
    for key, p in published["keys"].items():
        c = count_losses(p["published"], seqs.get(key, []))
        rows.append({
            "row": "key", "key": key, "spec": p["spec"], "rate_hz": p["rate_hz"],
            "achieved_hz": p["published"] / p["duration_s"], "skipped": p["skipped"],
            "late_p99_ms": p["late_p99_ms"], "late_max_ms": p["late_max_ms"],
            "payload_bytes": p["bytes"], "corrupt": corrupt.get(key, 0),
            **{k: v for k, v in asdict(c).items() if k != "first_missing"},
            "first_missing": list(c.first_missing),
        })
    file_bytes = sum(f.stat().st_size for f in _files(path))
    pub_total = sum(r["published"] for r in rows)
    rec_total = sum(r["recorded"] for r in rows)
    payload = sum(r["payload_bytes"] for r in rows)
    image = next((r for r in rows if r["spec"] == IMAGE), None)
    other = {k: len(v) for k, v in seqs.items() if k not in published["keys"]} | untyped
    total = {
        "row": "total", "key": "total", "spec": "total", "published": pub_total,
        "recorded": rec_total, "lost": pub_total - rec_total,
        "lost_pct": 100.0 * (pub_total - rec_total) / pub_total if pub_total else 0.0,
        "duplicates": sum(r["duplicates"] for r in rows),
        "corrupt": sum(r["corrupt"] for r in rows),
        "keys_published": len(rows),
        "keys_recorded": sum(1 for r in rows if r["recorded"] > 0),
        "other_channels": other,
        "foxglove_channels": sum(1 for k in other if k.startswith("/")),
        "duration_s": duration, "payload_bytes": payload,
        "payload_mb_per_s": payload / duration / 1e6,
        "messages_per_s": pub_total / duration,
        "file_bytes": file_bytes,
        "image_hz": image["achieved_hz"] if image else 0.0,
        "image_late_p99_ms": image["late_p99_ms"] if image else 0.0,
        "image_size": f"{published.get('width', WIDTH)}x{published.get('height', HEIGHT)}",
        "publisher_processes": len(published["processes"]),
        "publisher_cpu_pct": 100.0 * published["cpu_s"] / duration,
        **{k: v for k, v in run.items() if k.startswith("recorder_")},
    }
    total.update(read_speed(path))
    # every channel's payload (the Foxglove channels too) against the bytes on disk
    total["recorded_payload_bytes"] = total.pop("read_payload_bytes")
    total["compression_ratio"] = (total["recorded_payload_bytes"] / file_bytes
                                  if file_bytes else 0.0)
    total.update(replay_speed(path, workdir))
    return [*rows, total]


def _files(path: Path) -> list[Path]:
    from activeteleop.tools.recording import mcap_io

    return mcap_io.recording_files(path)


def run(duration_s: float = DURATION_S, width: int = WIDTH, height: int = HEIGHT,
        rates: Mapping[str, float] | None = None, progress: bool | None = None,
        keep: str | Path | None = None, recorder_args: Sequence[str] = (),
        one_process: bool = False) -> list[dict]:
    """The whole benchmark; rows as in `analyse`. keep: copy the recording there;
    recorder_args: more arguments of `activeteleop record` (e.g. its settings file);
    one_process: all keys from one publisher process (default: one per service)."""
    rates = dict(RATES if rates is None else rates)
    for spec, hz in rates.items():
        split_spec(spec)
        if not hz > 0:
            raise ValueError(f"rate of {spec} must be > 0")
    progress = sys.stderr.isatty() if progress is None else progress
    workdir = Path(tempfile.mkdtemp(prefix="bench-recorder-"))
    try:
        measured = record_run(workdir, duration_s, width, height, rates, progress,
                              recorder_args, one_process)
        measured["published"]["width"], measured["published"]["height"] = width, height
        _say("reading the recording back, counting, replaying offline")
        rows = analyse(measured, workdir)
        if keep is not None:
            shutil.copy(measured["mcap"], keep)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return rows


def format_table(rows: list[dict]) -> str:
    head = ("rate_hz", "achieved_hz", "published", "recorded", "lost", "lost_%", "gaps", "dup",
            "MB")
    lines = [f"{'key (activeteleop/v1/' + VEHICLE + '/...)':<28}" + "".join(
        f"{h:>12}" for h in head)]
    for r in rows:
        rate = (f"{r['rate_hz']:>12.1f}{r['achieved_hz']:>12.2f}" if r["row"] == "key"
                else " " * 24)
        gaps = r.get("gaps", "")
        lines.append(f"{r['spec']:<28}{rate}{r['published']:>12d}{r['recorded']:>12d}"
                     f"{r['lost']:>12d}{r['lost_pct']:>12.3f}{gaps:>12}{r['duplicates']:>12d}"
                     f"{r['payload_bytes'] / 1e6:>12.2f}")
    return "\n".join(lines)


def summary_lines(t: dict) -> list[str]:
    """The run's figures (the total row) as text."""
    verdict = "met" if t["lost_pct"] < TARGET_LOST_PCT else "NOT met"
    other = t["other_channels"]
    return [
        f"bus payload {t['payload_bytes'] / 1e6:.1f} MB in {t['duration_s']:.2f} s = "
        f"{t['payload_mb_per_s']:.1f} MB/s, {t['messages_per_s']:.0f} messages/s",
        f"file {t['file_bytes'] / 1e6:.1f} MB for {t['recorded_payload_bytes'] / 1e6:.1f} MB of "
        f"recorded payload (every channel): compression ratio {t['compression_ratio']:.2f}; "
        f"besides the published keys {sum(other.values())} messages on {len(other)} other "
        f"channels ({t['foxglove_channels']} Foxglove)",
        f"recorder: {t['recorder_cpu_pct']:.0f} % of one core while publishing, "
        f"{t['recorder_finish_s']:.2f} s to finish after SIGINT "
        f"({t['recorder_finish_cpu_s']:.2f} s CPU), peak RSS {t['recorder_peak_rss_mb']:.0f} MB; "
        f"{t['corrupt']} undecodable",
        f"publishers ({t['publisher_processes']} processes): camera {t['image_size']} at "
        f"{t['image_hz']:.2f} Hz achieved (lateness p99 {t['image_late_p99_ms']:.1f} ms), "
        f"{t['publisher_cpu_pct']:.0f} % of one core in all",
        f"offline replay: {t['replay_inputs']} estimator inputs ({t['replay_frames']} frames) in "
        f"{t['replay_s']:.2f} s = {t['replay_inputs_per_s']:.0f} inputs/s, "
        f"{t['replay_frames_per_s']:.0f} frames/s (reading + decoding the file "
        f"{t['replay_read_decode_s']:.2f} s of it; the estimator alone "
        f"{t['replay_estimator_inputs_per_s']:.0f} inputs/s)",
        f"raw read (mcap_io.iter_messages): {t['read_messages']} messages in {t['read_s']:.2f} s"
        f" = {t['read_messages_per_s']:.0f} messages/s, {t['read_mb_per_s']:.0f} MB/s payload",
        f"target lost < {TARGET_LOST_PCT:g} %: {t['lost_pct']:.3f} % "
        f"({t['lost']} of {t['published']}), {verdict}",
    ]


def main(json_path: str | None = None, duration_s: float | None = None, **kwargs) -> int:
    """`activeteleop bench recorder`: run, print the table and the figures, write the rows."""
    duration_s = DURATION_S if duration_s is None else duration_s
    rows = run(duration_s=duration_s, **kwargs)
    total = rows[-1]
    print(f"recorder (python -m activeteleop record, a separate process) against publisher "
          f"processes, {duration_s:g} s over Zenoh on 127.0.0.1; {os.cpu_count()} CPUs, shared")
    print(format_table(rows))
    for line in summary_lines(total):
        print(line)
    write_rows(json_path, rows)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--publish", required=True, metavar="OUT",
                        help="run the publisher process (the benchmark starts it); counts to OUT")
    parser.add_argument("--duration", type=float, default=DURATION_S)
    parser.add_argument("--width", type=int, default=WIDTH)
    parser.add_argument("--height", type=int, default=HEIGHT)
    parser.add_argument("--rates", default=None, help="JSON {service/topic: Hz}")
    a = parser.parse_args()
    sys.exit(publisher_main(a.publish, a.duration, a.width, a.height,
                            json.loads(a.rates) if a.rates else RATES))
