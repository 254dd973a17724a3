"""`activeteleop run report`: records the bus to memory and writes CSV files into the out folder.

A passive Zenoh shell (no pure node): it subscribes to UavState, AssistiveForce, MasterState,
FeatureMap, Bearings, CameraImage, VelocityCommand, GpsFix, VelocityMeasurement and every
service's ServiceStatus, keeps one row per received message (its arrival time ``recv_ns`` on the
bus clock, ``time.time_ns()``, the header's ``stamp_ns``, ``seq`` and ``source``, and the few
values the report needs), and writes them to ``<out>/record/<table>.csv`` every `flush_s`
seconds and at shutdown (SIGINT/SIGTERM), each file written to a temporary name then renamed.
The out folder is `out` of the settings, else ``ACTIVETELEOP_OUT`` (set by the launcher); with
neither, nothing is written. `meta.json` holds the collector's own drop counters and times.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from activeteleop.protocol import keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import zenoh_config, zenoh_node
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import ZenohNode

SERVICE = "report"
RECORD_DIR = "record"
_log = logging.getLogger(__name__)

BASE = ("recv_ns", "stamp_ns", "seq", "source")


@dataclass(frozen=True)
class ReportSettings:
    out: str = ""          # "" -> ACTIVETELEOP_OUT
    flush_s: float = 10.0  # rewrite the CSV files this often (<= 0: only at shutdown)
    images: bool = True    # record the camera image stamps (decodes every image)


def _base(recv_ns: int, h: pb.Header) -> list[Any]:
    return [recv_ns, h.stamp_ns, h.seq, h.source]


def _uav_state(m: pb.UavState) -> list[list[Any]]:
    p, v = m.position_m, m.velocity_mps
    return [[p.x, p.y, p.z, v.x, v.y, v.z, int(m.mode == pb.FLIGHT_MODE_HOVER)]]


def _force(m: pb.AssistiveForce) -> list[list[Any]]:
    return [[m.f_a_n.x, m.f_a_n.y, m.j_bar_mps.x, m.j_bar_mps.y, m.features_in_view]]


def _master_state(m: pb.MasterState) -> list[list[Any]]:
    return [[*m.f_m[:2], *m.x_m[:2], int(m.force_fresh), int(m.feedback_enabled)]]


def _map(m: pb.FeatureMap) -> list[list[Any]]:
    a = messages.feature_map_arrays(m)
    return [[int(i), *a.positions[k].tolist(), int(a.tracked[k]), float(a.inverse_depth[k]),
             float(a.inverse_depth_var[k])] for k, i in enumerate(a.ids)]


def _bearings(m: pb.Bearings) -> list[list[Any]]:
    return [[len(m.feature_ids), m.image_seq]]


def _command(m: pb.VelocityCommand) -> list[list[Any]]:
    return [[m.v_s_mps.x, m.v_s_mps.y]]


def _nothing(_m: Any) -> list[list[Any]]:
    return [[]]


#: table name -> (publishing service, topic, extra columns, row extractor)
TABLES: dict[str, tuple[str, str, tuple[str, ...], Callable[[Any], list[list[Any]]]]] = {
    "uav_state": ("uav-sim", "state", ("x", "y", "z", "vx", "vy", "vz", "hover"), _uav_state),
    "force": ("estimator", "force", ("fa_x", "fa_y", "jbar_x", "jbar_y", "in_view"), _force),
    "master_state": ("master", "state", ("fm_x", "fm_y", "xm_x", "xm_y", "fresh", "feedback"),
                     _master_state),
    "map": ("estimator", "map", ("id", "x", "y", "z", "tracked", "chi", "chi_var"), _map),
    "bearings": ("vision", "bearings", ("n", "image_seq"), _bearings),
    "image": ("uav-sim", "camera/image", (), _nothing),
    "command": ("master", "command", ("vx", "vy"), _command),
    "gps": ("uav-sim", "gps", (), _nothing),
    "velocity": ("uav-sim", "velocity", (), _nothing),
}
STATUS_COLUMNS = (*BASE, "service", "key", "drops")


class Recorder:
    """Rows per table, appended by the subscribers' threads (thread-safe)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rows: dict[str, list[list[Any]]] = {name: [] for name in TABLES}
        self.rows["status"] = []

    def columns(self, table: str) -> tuple[str, ...]:
        if table == "status":
            return STATUS_COLUMNS
        return (*BASE, *TABLES[table][2])

    def handler(self, table: str) -> Callable[[Any], None]:
        extract = TABLES[table][3]

        def on_message(msg: Any) -> None:
            recv = zenoh_node.now_ns()
            base = _base(recv, msg.header)
            rows = [base + extra for extra in extract(msg)]
            with self.lock:
                self.rows[table].extend(rows)

        return on_message

    def status_handler(self, service: str) -> Callable[[pb.ServiceStatus], None]:
        def on_status(msg: pb.ServiceStatus) -> None:
            base = _base(zenoh_node.now_ns(), msg.header)
            rows = [base + [service, key, int(n)] for key, n in sorted(msg.drops_by_key.items())]
            rows = rows or [base + [service, "", 0]]
            with self.lock:
                self.rows["status"].extend(rows)

        return on_status

    def write(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        with self.lock:
            snapshot = {name: list(rows) for name, rows in self.rows.items()}
        for name, rows in snapshot.items():
            tmp = folder / f".{name}.csv.tmp"
            with tmp.open("w", newline="", encoding="utf-8") as fh:
                writer = csv.writer(fh)
                writer.writerow(self.columns(name))
                writer.writerows(rows)
            os.replace(tmp, folder / f"{name}.csv")


def out_folder(s: ReportSettings) -> Path | None:
    text = s.out or os.environ.get(zenoh_config.ENV_OUT, "")
    return Path(text) / RECORD_DIR if text else None


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_settings(config, SERVICE, ReportSettings())
    folder = out_folder(s)
    if folder is None:
        _log.warning("no out folder (settings 'out' or %s): recording to memory only",
                     zenoh_config.ENV_OUT)
    rec = Recorder()
    zn = ZenohNode(SERVICE)
    started = zenoh_node.now_ns()

    def dump() -> None:
        if folder is None:
            return
        rec.write(folder)
        meta = {"vehicle": zn.vehicle, "started_ns": started, "written_ns": zenoh_node.now_ns(),
                "collector_drops_by_key": zn.drops.by_key(),
                "collector_drops_by_kind": zn.drops.by_kind()}
        tmp = folder / ".meta.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, folder / "meta.json")

    try:
        for table, (service, topic, _, _) in TABLES.items():
            if table == "image" and not s.images:
                continue
            zn.subscribe(service, topic, rec.handler(table))
        for service in keys.TOPICS:
            zn.subscribe(service, keys.STATUS_TOPIC, rec.status_handler(service))
        zn.ready()
        period = s.flush_s if s.flush_s > 0 else None
        while not zn.stop.wait(period if period is not None else 3600.0):
            if period is not None:
                try:
                    dump()
                except OSError:
                    _log.exception("writing the record failed")
        dump()
        if folder is not None:
            counts = {name: len(rows) for name, rows in rec.rows.items()}
            _log.info("record written to %s: %s", folder, counts)
    finally:
        zn.close()
    return 0
