"""`activeteleop run recorder` and `activeteleop record`: the bus into MCAP.

A passive Zenoh shell around recorder.McapRecorder: it subscribes to key expressions (default
``activeteleop/v1/**``), and records every sample raw -- the exact payload bytes, never decoded,
on a channel named after the sample's key, with the arrival time on the bus clock
(``time.time_ns()``) as log and publish time and a per-key sequence number counting from 0.
The Zenoh callbacks only queue the samples; one writer thread compresses and writes, so a slow
disk does not stall the session. With ``foxglove`` (the default) the writer also converts each
sample with services.viz.scene.FoxgloveScenes and records the Foxglove channels it gives
(``/tf``, ``/<vehicle>/scene``, ``/<vehicle>/camera/image``, ...: topics that no Zenoh key can
have) at the sample's log time, so the file opens in Foxglove as a 3D scene with the image;
the raw channels stay exactly what was on the bus. On SIGINT/SIGTERM (or after ``duration_s``)
the subscribers are undeclared, the queue is drained and the file is finished. The service
declares its liveliness token and publishes its ServiceStatus like every service (and records
it, if it matches).

Settings (TOML table ``[recorder]``, see settings.load_settings): ``out`` (the MCAP file; ""
-> ``$ACTIVETELEOP_OUT/recording.mcap``, else ``recording.mcap``), ``keys``, ``chunk_size``,
``max_bytes`` and ``max_duration_s`` (rotation, 0 = off; see recorder), ``duration_s`` (0 = until
stopped), ``foxglove`` (record the Foxglove channels too), ``foxglove_image`` (``jpeg``, the
default, or ``raw``: the Foxglove copy of the camera image, see services.viz.scene). An
existing recording is never overwritten: the file becomes ``<stem>.1<suffix>`` (then ``.2``,
...), see `unused_path`. A recorder the launcher restarts (a crash, a kill) leaves the earlier
file as it is (readable up to its last complete chunk) and writes the next part of the same
recording, ``<stem>-0001<suffix>``, ... (`recording_plan`): info, plot, report and replay read
the parts as one flight.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

from activeteleop.protocol import keys
from activeteleop.services.recorder.recorder import (
    DEFAULT_CHUNK_SIZE,
    ChannelSpec,
    McapRecorder,
    numbered_parts,
    part_path,
)
from activeteleop.services.runtime import run_state, state_dir, zenoh_config, zenoh_node
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import ZenohNode
from activeteleop.services.viz.scene import FoxgloveScenes, SceneConfig

SERVICE = "recorder"
DEFAULT_KEYS = (f"{keys.PREFIX}/{keys.VERSION}/**",)
DEFAULT_FILE = "recording.mcap"
_log = logging.getLogger(__name__)
_STOP = object()


@dataclass(frozen=True)
class RecorderSettings:
    out: str = ""
    keys: tuple[str, ...] = DEFAULT_KEYS
    chunk_size: int = DEFAULT_CHUNK_SIZE
    max_bytes: int = 0
    max_duration_s: float = 0.0
    duration_s: float = 0.0
    foxglove: bool = True
    foxglove_image: str = "jpeg"


def out_path(s: RecorderSettings) -> Path:
    if s.out:
        return Path(s.out)
    folder = os.environ.get(zenoh_config.ENV_OUT, "")
    return Path(folder) / DEFAULT_FILE if folder else Path(DEFAULT_FILE)


def unused_path(path: Path) -> Path:
    """path, or ``<stem>.1<suffix>``, ``<stem>.2<suffix>``, ... : the first name of which
    neither the file nor its first rotated part exists. A recorder never overwrites a
    recording (one restarted by the launcher keeps the file of its first run)."""
    candidate, n = path, 0
    while candidate.exists() or part_path(candidate, 0).exists():
        n += 1
        candidate = path.with_name(f"{path.stem}.{n}{path.suffix}")
    return candidate


@dataclass(frozen=True)
class RecordingPlan:
    """Where this run of the recorder writes: the recording's base path, the part it starts
    (0 for a new recording) and the file to open (the base, or a rotated recording's base)."""

    base: Path
    part: int
    path: Path


def recording_plan(wanted: Path, rotating: bool, env: dict[str, str] | None = None
                   ) -> RecordingPlan:
    """A new recording at unused_path(wanted), or, for a recorder the launcher restarted
    (ACTIVETELEOP_REPLACES) in a run whose folder remembers the recording (its state file,
    ACTIVETELEOP_STATE_DIR), the next part of that recording: ``<stem>-NNNN<suffix>`` after
    the parts already there, which tools.mcap_io.recording_files reads as one flight."""
    env = dict(os.environ) if env is None else env
    state = state_dir.path(f"recorder-{env.get(zenoh_config.ENV_SERVICE) or SERVICE}.json",
                           env)
    saved = state_dir.read_json(state) if state is not None else None
    if state_dir.restarted(env) and isinstance(saved, dict) and isinstance(saved.get("base"),
                                                                           str):
        base = Path(saved["base"])
        part = max((i for i, _ in numbered_parts(base)), default=0) + 1
        return RecordingPlan(base, part, base if rotating else part_path(base, part))
    base = unused_path(wanted)
    if state is not None:
        try:
            state_dir.write_json(state, {"base": str(base.resolve())})
        except OSError as exc:
            _log.warning("cannot remember the recording in %s: %s", state, exc)
    return RecordingPlan(base, 0, base)


class SampleWriter:
    """Queue of (key, payload, arrival ns) drained into a McapRecorder by one thread."""

    def __init__(self, recorder: McapRecorder, foxglove: bool = False,
                 foxglove_image: str = "jpeg") -> None:
        self.recorder = recorder
        self.scenes = FoxgloveScenes(SceneConfig(image_format=foxglove_image)) \
            if foxglove else None
        self.queue: queue.SimpleQueue = queue.SimpleQueue()
        self.received = 0
        self.failed = 0
        self.derived = 0
        self._seq: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def on_sample(self, sample) -> None:
        """Zenoh callback: queue the raw sample (never decodes)."""
        self.queue.put((str(sample.key_expr), sample.payload.to_bytes(), zenoh_node.now_ns()))
        self.received += 1

    def _run(self) -> None:
        while True:
            item = self.queue.get()
            if item is _STOP:
                return
            key, payload, t_ns = item
            seq = self._seq.get(key, 0)
            self._seq[key] = seq + 1
            try:
                self.recorder.write(key, payload, t_ns, t_ns, seq)
                if self.scenes is not None:
                    self._write_derived(key, payload, t_ns)
            except Exception:
                self.failed += 1
                if self.failed == 1:
                    _log.exception("writing a sample of %s failed", key)

    def _write_derived(self, key: str, payload: bytes, t_ns: int) -> None:
        for m in self.scenes.on_payload(key, payload):
            seq = self._seq.get(m.topic, 0)
            self._seq[m.topic] = seq + 1
            self.recorder.write(m.topic, m.payload, t_ns, t_ns, seq, spec=ChannelSpec(
                m.schema_name, m.schema_encoding, m.schema_data, m.message_encoding))
            self.derived += 1

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, then finish the file."""
        self.queue.put(_STOP)
        self._thread.join(timeout=timeout_s)
        self.recorder.close()


def run_metadata(s: RecorderSettings, env: dict[str, str] | None = None) -> dict[str, dict]:
    """The MCAP metadata of a recording: what ran (``activeteleop``: version, stack, vehicle,
    host role, start time) and the recorder's settings (``recorder.settings``)."""
    from activeteleop.services.runtime.package import installed_version

    env = dict(os.environ) if env is None else env
    run = {"version": installed_version(), "stack": env.get(zenoh_config.ENV_STACK, ""),
           "vehicle": env.get(zenoh_config.ENV_VEHICLE, zenoh_node.DEFAULT_VEHICLE),
           "role": env.get(zenoh_config.ENV_ROLE, ""),
           "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    settings = {name: json.dumps(getattr(s, name)) for name in s.__dataclass_fields__}
    return {"activeteleop": run, "recorder.settings": settings}


def record(s: RecorderSettings, stop: threading.Event | None = None,
           require_peer: bool = False) -> int:
    """Record until SIGINT/SIGTERM, `stop` or s.duration_s; returns the exit code (1, and
    nothing written, when require_peer and no other Zenoh node is reached within 3 s)."""
    zn = ZenohNode(SERVICE, attach=require_peer)
    zn.serve_settings(s)
    if require_peer and not run_state.wait_for_peer(zn.session):
        print(f"activeteleop record: {run_state.NO_STACK}", file=sys.stderr, flush=True)
        zn.close()
        return 1
    rotating = bool(s.max_bytes or s.max_duration_s)
    plan = recording_plan(out_path(s), rotating)
    if plan.part:
        _log.warning("restarted: the recording %s goes on in part %d", plan.base, plan.part)
    elif plan.base != out_path(s):
        _log.warning("%s exists: recording into %s", out_path(s), plan.base)
    metadata = run_metadata(s)
    metadata["recording.part"] = {"base": plan.base.name, "index": str(plan.part)}
    rec = McapRecorder(plan.path, chunk_size=s.chunk_size, max_bytes=s.max_bytes or None,
                       max_duration_s=s.max_duration_s or None, metadata=metadata,
                       first_part=plan.part if rotating else 0)
    path = plan.path
    writer = SampleWriter(rec, foxglove=s.foxglove, foxglove_image=s.foxglove_image)
    try:
        for pattern in s.keys:
            zn.subscribe_raw(pattern, writer.on_sample)
        zn.ready()
        _log.info("recording %s into %s", ", ".join(s.keys), path)
        end = time.monotonic() + s.duration_s if s.duration_s > 0 else None
        while not zn.stop.is_set() and not (stop is not None and stop.is_set()):
            zn.stop.wait(0.1)
            if end is not None and time.monotonic() >= end:
                break
    finally:
        zn.unsubscribe()
        writer.close()
        zn.close()
    files = ", ".join(str(p) for p in rec.files) or "(no message, no file)"
    _log.info("recorded %d samples and %d Foxglove messages of %d samples received (%d payload "
              "bytes in all) into %s", rec.messages - writer.derived, writer.derived,
              writer.received, rec.bytes, files)
    print(f"recorder: {rec.messages - writer.derived} bus messages + {writer.derived} Foxglove "
          f"messages, {rec.bytes} payload bytes -> {files}", flush=True)
    return 0 if writer.failed == 0 else 1


def main(config: str | None = None, require_peer: bool = False, **overrides) -> int:
    """require_peer: `activeteleop record` by hand, which must find a stack to record (a
    launcher's recorder always has its launcher)."""
    zenoh_node.configure_logging(SERVICE)
    s = load_settings(config, SERVICE, RecorderSettings())
    s = replace(s, **{k: v for k, v in overrides.items() if v is not None})
    s = replace(s, keys=tuple(s.keys))
    return record(s, require_peer=require_peer)
