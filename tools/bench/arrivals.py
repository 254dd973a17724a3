"""Where an image's time goes on its way to the pilot's hand: arrival times per stage.

`ArrivalProbe` starts a small process of its own (`python -m activeteleop.tools.bench.arrivals`)
that joins the running stack and notes when each image, its bearings and its force arrive, by
the image's stamp, which all three carry. It runs in SCHED_FIFO just above vision and the
estimator (PROBE_PRIORITY; where the system refuses, at normal priority, and its notes then
include its own wake-ups; the summary says which), so what it sees is when a message can
first be had, not when an idle observer got round to it. `stages` turns its notes and the
master's own stamps of each force (MasterState: its arrival there, and the tick that first
applied it) into per-image stage times:

- render and send: image stamp (the simulator's tick that asked for it) -> image here;
- vision: image here -> bearings here (transfer to vision, ArUco, bearings, transfer back);
- estimator and send: bearings here -> force at the master;
- to the hand: force at the master -> the master tick that first applied it;
- image to applied, the sum.

One host, one clock: the differences are true latencies.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from activeteleop.tools.report.figures import percentiles

#: (name, publishing service, topic) of the messages whose arrival is noted.
TOPICS = (("image", "uav-sim", "camera/image"), ("bearings", "vision", "bearings"),
          ("force", "estimator", "force"))
#: stage -> (from, to): columns of the per-image table (stamp; image, bearings, force here;
#: received, applied at the master)
STAGES = {"render_and_send": ("stamp", "image"), "vision": ("image", "bearings"),
          "estimator_and_send": ("bearings", "received"), "to_the_hand": ("received", "applied"),
          "image_to_applied": ("stamp", "applied")}
#: Just above vision and the estimator (runtime/realtime.py's PERCEPTION), below the loops.
PROBE_PRIORITY = 41


class ArrivalProbe:
    """The probe process on the stack's bus (module doc): `close` stops it and returns its
    notes, name -> {image stamp: arrival ns}."""

    def __init__(self, env: Mapping[str, str], vehicle: str, notes: Path,
                 priority: int = PROBE_PRIORITY) -> None:
        self.notes = notes
        self.realtime: str | None = None      # what the probe got, once closed
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "activeteleop.tools.bench.arrivals", "--vehicle", vehicle,
             "--notes", str(notes), "--priority", str(priority)], env={**os.environ, **env},
            stdin=subprocess.DEVNULL)

    def close(self, timeout_s: float = 10.0) -> dict[str, dict[int, int]]:
        self._proc.send_signal(signal.SIGTERM)
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if not self.notes.exists():
            return {}
        raw = json.loads(self.notes.read_text())
        self.realtime = raw.pop("realtime")
        return {name: {int(k): int(v) for k, v in seen.items()} for name, seen in raw.items()}


def stages(arrivals: Mapping[str, Mapping[int, int]],
           master: Mapping[str, Mapping[int, int]]) -> dict[str, dict[str, Any]]:
    """Percentiles (ms) of each stage of STAGES over the images that reached its end (pure).
    arrivals: the probe's notes, name -> {image stamp: arrival ns}; master: "received" and
    "applied", each {force (image) stamp: ns}."""
    columns = {name: arrivals.get(name, {}) for name, _, _ in TOPICS}
    columns.update(received=master.get("received", {}), applied=master.get("applied", {}))
    out = {}
    for stage, (start, end) in STAGES.items():
        ends = columns[end]
        if start == "stamp":
            values = [t - stamp for stamp, t in ends.items()]
        else:
            begins = columns[start]
            values = [t - begins[stamp] for stamp, t in ends.items() if stamp in begins]
        out[stage] = percentiles(np.asarray(values, dtype=float) * 1e-6)
    return out


def _run(vehicle: str, notes: Path, priority: int) -> int:
    """The probe process: note arrivals until SIGTERM, then write them to `notes`."""
    from activeteleop.protocol import codec, keys
    from activeteleop.services.runtime import zenoh_config
    from activeteleop.services.runtime.realtime import realtime_thread

    refused = realtime_thread(priority)       # before the session: its threads inherit it

    seen: dict[str, dict[int, int]] = {name: {} for name, _, _ in TOPICS}
    lock = threading.Lock()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def note(name: str, decode: codec.Decoder, sample: Any) -> None:
        now = time.time_ns()
        msg = decode(sample.payload.to_bytes(), str(sample.key_expr))
        if msg is not None:
            with lock:
                seen[name].setdefault(int(msg.header.stamp_ns), now)

    session = zenoh_config.open_session()
    subs = []
    for name, service, topic in TOPICS:
        key = keys.key(vehicle, service, topic)
        decode = codec.decoder_for_key(key)
        subs.append(session.declare_subscriber(
            key, lambda sample, name=name, decode=decode: note(name, decode, sample)))
    stop.wait()
    for sub in subs:
        sub.undeclare()
    session.close()
    with lock:
        tmp = notes.with_suffix(".tmp")
        tmp.write_text(json.dumps({**seen, "realtime": refused or f"SCHED_FIFO {priority}"}))
        os.replace(tmp, notes)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", default="uav1")
    parser.add_argument("--notes", type=Path, required=True)
    parser.add_argument("--priority", type=int, default=PROBE_PRIORITY)
    args = parser.parse_args()
    sys.exit(_run(args.vehicle, args.notes, args.priority))
