"""`activeteleop bench replay-order`: does a live estimator keep stamp order on a fast replay?

A recorded lockstep run (tools/lockstep/recording.py: 5 s, 1 kHz velocity and commands, 30 Hz
images, 8 features) is replayed `--into estimator` (tools/recording/replay_into.py, real
processes over Zenoh on 127.0.0.1) at each rate, with the estimator's InputBuffer waiting at
most each of the `waits` for a frame's telemetry (deploy/replay-estimator.toml with that
`max_sample_wait_s`). Every map the fresh estimator published is compared with the offline
replay's map at the same image stamp (the lockstep order, bit for bit the session's estimates).
Per (wait, rate): the maps compared, how many were bit-equal, the largest relative inverse-depth
difference, and the estimator's own counts of frames released on the time-out and samples that
came after their frame (from its last log line). docs/recording.md has the table."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import numpy as np

from activeteleop.protocol import codec, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.bench.rows import write_rows
from activeteleop.tools.lockstep.recording import record_lockstep_run
from activeteleop.tools.recording import mcap_io, replay, replay_into

RATES = (1.0, 2.0, 4.0, 8.0)
WAITS_S = (0.05, 1.0)
_COUNTS = re.compile(r"(\d+) frames released on time-out.*?(\d+) samples late")


def _maps(path: Path) -> dict[int, messages.FeatureMapArrays]:
    got, _ = mcap_io.read_messages(path)
    decode = codec.Decoder(pb.FeatureMap)
    out = {}
    for m in got:
        if m.key.endswith("/estimator/map"):
            msg = decode(m.payload)
            if msg is not None:
                out.setdefault(msg.header.stamp_ns, messages.feature_map_arrays(msg))
    return out


def _stack_with_wait(folder: Path, wait_s: float) -> Path:
    config = folder / f"estimator-wait-{wait_s:g}.toml"
    config.write_text(f"[estimator]\nmax_sample_wait_s = {wait_s!r}\n")
    text = replay_into.stack_file("estimator").read_text()
    assert "{stack_dir}/config/estimator-replay.toml" in text
    stack = folder / f"replay-wait-{wait_s:g}.toml"
    stack.write_text(text.replace("{stack_dir}/config/estimator-replay.toml", str(config)))
    return stack


def run(rates=RATES, waits_s=WAITS_S, out=print) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        flight = folder / "lockstep.mcap"
        record_lockstep_run(flight)
        offline = replay.replay_offline(flight, folder / "offline.mcap", progress=False)
        reference = _maps(offline.out_files[0])
        for wait_s in waits_s:
            stack = _stack_with_wait(folder, wait_s)
            for rate in rates:
                run_dir = folder / f"w{wait_s:g}-r{rate:g}"
                res = replay_into.replay_into(flight, "estimator", run_dir, rate=rate,
                                              progress=False, echo=lambda _: None,
                                              stack=stack)
                fresh = _maps(res.recording[0]) if res.recording else {}
                diffs = [float(np.max(np.abs(a.inverse_depth / reference[t].inverse_depth - 1)))
                         if np.array_equal(a.ids, reference[t].ids) else np.inf
                         for t, a in fresh.items() if t in reference]
                log = (run_dir / "logs" / "estimator.log").read_text()
                counts = _COUNTS.findall(log)
                timed_out, late = (int(counts[-1][0]), int(counts[-1][1])) if counts else (-1, -1)
                row = {"wait_ms": 1e3 * wait_s, "rate": rate, "maps": len(diffs),
                       "bit_equal": sum(d == 0.0 for d in diffs),
                       "max_rel_diff": max(diffs) if diffs else None,
                       "frames_timed_out": timed_out, "samples_late": late,
                       "frames": len(reference)}
                rows.append(row)
                out(f"  wait {row['wait_ms']:6.0f} ms  rate {rate:4g}x  maps {row['maps']:3d}  "
                    f"bit-equal {row['bit_equal']:3d}  max rel diff {row['max_rel_diff']:.2e}  "
                    f"frames on time-out {timed_out:4d}/{len(reference)}  late samples {late}")
    return rows


def main(json_path: str | None = None) -> int:
    print("replay-order: a recorded 5 s lockstep run (1 kHz telemetry) replayed into a fresh "
          "estimator; its maps against the offline replay's at the same image stamps")
    rows = run()
    write_rows(json_path, rows)
    return 0
