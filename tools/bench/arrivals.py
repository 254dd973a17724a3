"""Where an image's time goes on its way to the pilot's hand: arrival times per stage.

`ArrivalProbe` joins the running stack (the bench's own process, at normal priority and
otherwise idle, unlike the recorder at nice 10) and notes when each image, its bearings and
its force arrive, by the image's stamp, which all three carry. `stages` turns them, with the
master's own stamps of when it first applied each force (MasterState), into per-image stage
times:

- render and send: image stamp (the simulator's tick that asked for it) -> image here;
- vision: image here -> bearings here (transfer to vision, ArUco, bearings, transfer back);
- estimator: bearings here -> force here;
- to the hand: force here -> the master tick that first applied it;
- image -> force here and image -> applied, the sums.

One host, one clock: the differences are true latencies, each within the probe's own
scheduling delay (its arrival notes are taken in Zenoh's callback thread).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from activeteleop.protocol import codec, keys
from activeteleop.tools.report import percentiles

#: (name, publishing service, topic) of the messages whose arrival is noted.
TOPICS = (("image", "uav-sim", "camera/image"), ("bearings", "vision", "bearings"),
          ("force", "estimator", "force"))
#: stage -> (from, to): columns of the per-image table (stamp, image, bearings, force, applied)
STAGES = {"render_and_send": ("stamp", "image"), "vision": ("image", "bearings"),
          "estimator": ("bearings", "force"), "to_the_hand": ("force", "applied"),
          "image_to_force_here": ("stamp", "force"), "image_to_applied": ("stamp", "applied")}


class ArrivalProbe:
    """Arrival times (ns, bus clock) of the stack's images, bearings and forces by image stamp
    (module doc). `close` ends the session."""

    def __init__(self, env: Mapping[str, str], vehicle: str = "uav1") -> None:
        from activeteleop.services.runtime import zenoh_config

        self.arrivals: dict[str, dict[int, int]] = {name: {} for name, _, _ in TOPICS}
        self._lock = threading.Lock()
        self._session = zenoh_config.open_session(env)
        self._subs = []
        for name, service, topic in TOPICS:
            key = keys.key(vehicle, service, topic)
            decode = codec.decoder_for_key(key)
            self._subs.append(self._session.declare_subscriber(
                key, lambda sample, name=name, decode=decode: self._note(name, decode, sample)))

    def _note(self, name: str, decode: codec.Decoder, sample: Any) -> None:
        now = time.time_ns()
        msg = decode(sample.payload.to_bytes(), str(sample.key_expr))
        if msg is None:
            return
        with self._lock:
            self.arrivals[name].setdefault(int(msg.header.stamp_ns), now)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._session.close()


def stages(arrivals: Mapping[str, Mapping[int, int]], applied: Mapping[int, int]
           ) -> dict[str, dict[str, Any]]:
    """Percentiles (ms) of each stage of STAGES over the images that reached its end (pure).
    arrivals: name -> {image stamp: arrival ns}; applied: {force (image) stamp: tick ns}."""
    columns = {"image": arrivals.get("image", {}), "bearings": arrivals.get("bearings", {}),
               "force": arrivals.get("force", {}), "applied": applied}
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
