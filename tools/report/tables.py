"""The tables the run's figures are drawn from: a few values per bus message, one row each.

Every row starts with ``recv_ns`` (when the recorder received it: the MCAP log time, on the bus
clock), the header's ``stamp_ns``, ``seq`` and ``source``; then the table's own columns. A
FeatureMap gives one row per feature, a ServiceStatus one row per key it counted drops on (or
one empty row). `Tables.write` saves them as ``<table>.csv`` (tools.report.read_record reads
them back), so a flight's numbers can be taken into a spreadsheet.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb

BASE = ("recv_ns", "stamp_ns", "seq", "source")


def _uav_state(m: pb.UavState) -> list[list[Any]]:
    p, v = m.position_m, m.velocity_mps
    return [[p.x, p.y, p.z, v.x, v.y, v.z, int(m.mode == pb.FLIGHT_MODE_HOVER)]]


def _force(m: pb.AssistiveForce) -> list[list[Any]]:
    return [[m.f_a_n.x, m.f_a_n.y, m.j_bar_mps.x, m.j_bar_mps.y, m.features_in_view]]


def _master_state(m: pb.MasterState) -> list[list[Any]]:
    return [[*m.f_m[:2], *m.x_m[:2], int(m.force_fresh), int(m.feedback_enabled),
             m.force_stamp_ns, m.force_received_ns, m.force_applied_ns]]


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
    "master_state": ("master", "state", ("fm_x", "fm_y", "xm_x", "xm_y", "fresh", "feedback",
                                         "force_stamp_ns", "force_received_ns",
                                         "force_applied_ns"), _master_state),
    "map": ("estimator", "map", ("id", "x", "y", "z", "tracked", "chi", "chi_var"), _map),
    "bearings": ("vision", "bearings", ("n", "image_seq"), _bearings),
    "command": ("master", "command", ("vx", "vy"), _command),
    "gps": ("uav-sim", "gps", (), _nothing),
    "velocity": ("uav-sim", "velocity", (), _nothing),
}
STATUS = "status"
STATUS_COLUMNS = (*BASE, "service", "key", "drops")
#: (service, topic) -> table
BY_TOPIC = {(service, topic): name for name, (service, topic, _, _) in TABLES.items()}


class Tables:
    """The rows of every table (`add`, `add_status`), written as CSV files by `write`."""

    def __init__(self) -> None:
        self.rows: dict[str, list[list[Any]]] = {name: [] for name in (*TABLES, STATUS)}

    @staticmethod
    def columns(table: str) -> tuple[str, ...]:
        return STATUS_COLUMNS if table == STATUS else (*BASE, *TABLES[table][2])

    def add(self, table: str, msg: Any, recv_ns: int) -> None:
        h = msg.header
        base = [recv_ns, h.stamp_ns, h.seq, h.source]
        self.rows[table].extend(base + extra for extra in TABLES[table][3](msg))

    def add_status(self, service: str, msg: pb.ServiceStatus, recv_ns: int) -> None:
        h = msg.header
        base = [recv_ns, h.stamp_ns, h.seq, h.source]
        rows = [base + [service, key, int(n)] for key, n in sorted(msg.drops_by_key.items())]
        self.rows[STATUS].extend(rows or [base + [service, "", 0]])

    def write(self, folder: Path) -> None:
        """``<folder>/<table>.csv`` for every table, each written to a temporary name first."""
        folder.mkdir(parents=True, exist_ok=True)
        for name, rows in self.rows.items():
            tmp = folder / f".{name}.csv.tmp"
            with tmp.open("w", newline="", encoding="utf-8") as fh:
                writer = csv.writer(fh)
                writer.writerow(self.columns(name))
                writer.writerows(rows)
            os.replace(tmp, folder / f"{name}.csv")
