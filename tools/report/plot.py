"""`activeteleop plot FILE.mcap --out DIR`: the report of a recording, PNG plots, summary.json
and report.md; the main job (`make run`, tools.main_job) draws its report with it too.

The recording (one file, or the base name of a rotated one; a truncated file is read up to its
last complete chunk, tools.mcap_io) is turned into tables (tools.recording_tables): every
message of a key ``activeteleop/v1/<vehicle>/<service>/<topic>`` that names a table is decoded
(codec) and split into rows by that table's own extractor, with the MCAP log time (the
recorder's receive time) as ``recv_ns``. The tables are written to ``DIR/record/*.csv`` and read
back with tools.report.read_record, and the figures and metrics are tools.report's
(chi_errors, force_to_master, rates, drops).

Ground truth. ``recorded`` (the default) takes the last FeatureTruth the simulator published on
``<vehicle>/uav-sim/truth`` in the recording (none in a recording of a real vehicle: then no chi
error is plotted, and the summary says why); ``sim-default`` assumes the simulator's default
world, ``features(UavSimSettings())`` (for a recording made before uav-sim published its truth);
``none`` plots no chi error. The plot titles and summary.json name the truth used.

Writes DIR/chi_error.png and DIR/chi_tot.png (with truth), DIR/force.png, DIR/path.png (the UAV
path with the last map, over the true features when there are some), DIR/latency.png,
DIR/summary.json and DIR/report.md.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.experiments.output import write_json
from activeteleop.tools.recording import mcap_io
from activeteleop.tools.report import figures as report
from activeteleop.tools.report.tables import BY_TOPIC, Tables

TRUTH_CHOICES = ("recorded", "sim-default", "none")
RECORD_DIR = report.RECORD_DIR


def truth_by_id(msg: pb.FeatureTruth | None) -> np.ndarray | None:
    """The true features of a FeatureTruth as an array indexed by feature id ((max id + 1, 3),
    NaN rows for ids it does not name), or None for no message or an empty one."""
    if msg is None or not msg.feature_ids:
        return None
    ids, positions = messages.feature_truth_arrays(msg)
    dense = np.full((int(ids.max()) + 1, 3), np.nan)
    dense[ids] = positions
    return dense


def truth_features(choice: str, recorded: pb.FeatureTruth | None = None
                   ) -> tuple[np.ndarray | None, str]:
    """(true features by id or None, a description for titles and the summary); recorded: the
    recording's last FeatureTruth (recording_tables)."""
    if choice == "none":
        return None, "none"
    if choice == "recorded":
        true = truth_by_id(recorded)
        if true is None:
            return None, ("none: the recording has no uav-sim/truth (--truth sim-default assumes "
                          "the simulator's default world)")
        return true, "recorded (uav-sim/truth)"
    if choice == "sim-default":
        from activeteleop.services.uav_sim.service import UavSimSettings, features

        return (np.asarray(features(UavSimSettings()), dtype=float),
                "assumed: the simulator's default world (features(UavSimSettings()))")
    raise ValueError(f"truth must be one of {', '.join(TRUTH_CHOICES)}, got {choice!r}")


def recording_tables(path: str | Path | Sequence[str | Path], record_dir: Path
                     ) -> tuple[dict[str, dict[str, np.ndarray]], mcap_io.ReadReport,
                                dict[str, int], pb.FeatureTruth | None]:
    """The tables of a recording (tools.recording_tables, also written to record_dir as CSV),
    the ReadReport, drops by key (payloads that did not decode) and the last valid FeatureTruth
    (uav-sim/truth), all in one pass over the file."""
    by_topic = BY_TOPIC
    rec = Tables()
    counters = codec.DropCounters()
    decoders: dict[str, codec.Decoder] = {}
    read = mcap_io.ReadReport()
    truth: pb.FeatureTruth | None = None
    for m in mcap_io.iter_messages(path, read):
        try:
            _, service, topic = keys.parse(m.key)
        except ValueError:
            continue
        table = "status" if topic == codec.STATUS_TOPIC else by_topic.get((service, topic))
        if (service, topic) == ("uav-sim", "truth"):
            table = "truth"
        if table is None:
            continue
        dec = decoders.get(m.key)
        if dec is None:
            dec = decoders[m.key] = codec.decoder_for_key(m.key, counters,
                                                          allow_unknown_fields=True)
        msg = dec(m.payload, key=m.key)
        if msg is None:
            continue
        if table == "truth":
            truth = msg
            continue
        if table == "status":
            rec.add_status(service, msg, m.log_time_ns)
        else:
            rec.add(table, msg, m.log_time_ns)
    rec.write(Path(record_dir))
    return report.read_record(Path(record_dir)), read, counters.by_key(), truth


def _map_xy_error(est: np.ndarray | None, true: np.ndarray) -> float | None:
    """Median horizontal error (m) of the last map's features that have a true position."""
    if est is None:
        return None
    ids = est[:, 0].astype(int)
    ok = (ids >= 0) & (ids < len(true))
    ok[ok] = np.isfinite(true[ids[ok]]).all(axis=1)
    if not ok.any():
        return None
    return float(np.median(np.linalg.norm(est[ok, 1:3] - true[ids[ok], :2], axis=1)))


def _mean(values: np.ndarray) -> float | None:
    return float(np.mean(values)) if values.size else None


def plot_recording(path: str | Path | Sequence[str | Path], out_dir: str | Path,
                   truth: str = "recorded") -> dict[str, Any]:
    """Write the plots and summary.json of a recording into out_dir; returns the summary."""
    out = Path(out_dir)
    for each in [path] if isinstance(path, str | Path) else path:
        mcap_io.recording_files(each)            # not there or not MCAP: before any output
    out.mkdir(parents=True, exist_ok=True)
    rec, read, dropped, recorded = recording_tables(path, out / RECORD_DIR)
    true, truth_note = truth_features(truth, recorded)
    t0, t_end = report.time_span(rec)
    sec = report.seconds_since(t0)

    files: list[str] = []
    note = "" if true is None else f"\ntruth {truth_note}"
    chi_summary: dict[str, Any] = {"truth": truth_note}
    if true is not None:
        chi = report.chi_errors(rec, true)
        report.plot_chi_error(chi, sec, out / "chi_error.png", note)
        report.plot_chi_tot(chi, sec, out / "chi_tot.png", note)
        files += ["chi_error.png", "chi_tot.png"]
        n = chi["chi_tot"].size
        first = _mean(chi["chi_tot"][:min(3, n)])
        last = _mean(chi["chi_tot"][-3:] if n else chi["chi_tot"])
        chi_summary.update({
            "definition": "chi_tot = sum over tracked features of |chi_hat - 1/|p_i - p_uav||",
            "maps": int(n), "features": int(np.unique(chi["id"]).size),
            "chi_tot_first_per_m": first, "chi_tot_last_per_m": last,
            "chi_tot_drop_ratio": (1.0 - last / first) if first and last is not None else None,
            "chi_err_max_last_map_per_m": float(chi["chi_err"][chi["stamp_ns"]
                                                == chi["stamp_ns"].max()].max())
            if chi["chi_err"].size else None,
            "tracked_first": int(chi["n_tracked"][0]) if n else 0,
            "tracked_last": int(chi["n_tracked"][-1]) if n else 0,
            "chi_mean_first_per_m": first / max(int(chi["n_tracked"][0]), 1)
            if n and first is not None else None,
            "chi_mean_last_per_m": last / max(int(chi["n_tracked"][-1]), 1)
            if n and last is not None else None,
            "map_xy_error_median_last_m": _map_xy_error(report.last_map(rec), true),
        })

    report.plot_force(rec, sec, out / "force.png")
    report.plot_path(rec, true, out / "path.png", note,
                     truth_label="true features (assumed)" if truth == "sim-default"
                     else "true features")
    files += ["force.png", "path.png"]
    f, ms = rec.get("force"), rec.get("master_state")
    has_f = f is not None and f["recv_ns"].size > 0
    has_ms = ms is not None and ms["stamp_ns"].size > 0
    est = report.last_map(rec)

    match = report.force_to_master(rec)
    at_master = report.master_force_times(rec)
    b = rec.get("bearings")
    lat_bearings = (b["recv_ns"] - b["stamp_ns"]) * 1e-6 if b is not None else np.zeros(0)
    lat_force = (f["recv_ns"] - f["stamp_ns"]) * 1e-6 if has_f else np.zeros(0)
    lat_master = (match["applied_ns"] - match["force_recv_ns"]) * 1e-6
    lat_e2e = (match["applied_ns"] - match["image_ns"]) * 1e-6
    report.plot_latency(lat_force, lat_master, lat_e2e, out / "latency.png")
    files.append("latency.png")
    summary = {
        "recording": [str(p) for p in read.files],
        "read": {"messages": read.messages, "payload_bytes": read.bytes,
                 "complete": read.complete, "truncated": read.truncated,
                 "recovered_chunks": read.recovered_chunks, "errors": read.errors,
                 "summary": read.summary()},
        "undecodable_by_key": dropped,
        "duration_s": (t_end - t0) * 1e-9,
        "truth": truth_note,
        "chi": chi_summary,
        "force": {
            "fa_max_n": float(np.hypot(f["fa_x"], f["fa_y"]).max()) if has_f else None,
            "fm_max_n": float(np.hypot(ms["fm_x"], ms["fm_y"]).max()) if has_ms else None,
            "fresh_fraction": float(ms["fresh"].mean()) if has_ms else None,
        },
        "latency": {
            "image_to_bearings_at_recorder": report.percentiles(lat_bearings),
            "image_to_force_at_recorder": report.percentiles(lat_force),
            "force_to_master_applied": report.percentiles(lat_master),
            "image_to_master_applied": report.percentiles(lat_e2e),
            "image_to_force_at_master": report.percentiles(
                (at_master["received_ns"] - at_master["stamp_ns"]) * 1e-6),
            "image_to_applied_at_master": report.percentiles(
                (at_master["applied_ns"] - at_master["stamp_ns"]) * 1e-6),
        },
        "map_features_last": int(est.shape[0]) if est is not None else 0,
        "rates": report.rates(rec),
        "drops_by_service": report.drops(rec),
        "files": files,
    }
    summary = report.clean_json(summary)
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(report.markdown(summary), encoding="utf-8")
    return summary


def main(args) -> int:
    out = Path(args.out)
    try:
        summary = plot_recording(args.file, out, truth=args.truth)
    except (FileNotFoundError, ValueError) as exc:       # mcap_io.NotMcapError among them
        print(f"activeteleop plot: {exc}", file=sys.stderr)
        return 2
    print(f"read: {summary['read']['summary']}")
    print(f"truth: {summary['truth']}")
    c = summary["chi"]
    if "chi_tot_first_per_m" in c:
        print(f"chi_tot {report.fmt(c['chi_tot_first_per_m'])} -> "
              f"{report.fmt(c['chi_tot_last_per_m'])} 1/m over {c['maps']} maps")
    print(f"plots: {', '.join(str(out / name) for name in summary['files'])}")
    print(f"summary: {out / 'summary.json'}, report: {out / 'report.md'}")
    return 0
