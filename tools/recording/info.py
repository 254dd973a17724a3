"""`activeteleop info FILE.mcap`: what a recording holds, without opening a viewer.

The channels (topic, schema, encoding), their message counts and rates, the duration, the
profile and the metadata records (what ran: version, stack, vehicle; the recorder's settings),
of every part of the recording as one flight (rotated files, and the next parts a restarted
recorder wrote: tools.mcap_io.recording_files).
A finished file is read from its summary; a truncated one (a recorder killed, a disk full)
is read through to its last complete chunk (tools.mcap_io), and says so.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from activeteleop.tools.recording import mcap_io


def _from_summary(path: Path) -> dict[str, Any] | None:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        try:
            summary = reader.get_summary()
        except Exception:  # a footer cut short: read it the long way
            return None
        if summary is None or summary.statistics is None:
            return None
        stats = summary.statistics
        profile = reader.get_header().profile
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    channels = []
    for cid, ch in sorted(summary.channels.items(), key=lambda item: item[1].topic):
        schema = summary.schemas.get(ch.schema_id)
        channels.append({"topic": ch.topic, "messages": stats.channel_message_counts.get(cid, 0),
                         "schema": schema.name if schema else "",
                         "schema_encoding": schema.encoding if schema else "",
                         "message_encoding": ch.message_encoding})
    return {"file": str(path), "complete": True, "profile": profile,
            "start_ns": stats.message_start_time, "end_ns": stats.message_end_time,
            "messages": stats.message_count, "channels": channels, "metadata": metadata}


def _by_reading(path: Path) -> dict[str, Any]:
    messages, report = mcap_io.read_messages(path)
    schemas = mcap_io.channel_schemas(path) if report.complete else {}
    counts: dict[str, int] = {}
    for m in messages:
        counts[m.key] = counts.get(m.key, 0) + 1
    times = [m.log_time_ns for m in messages]
    return {"file": str(path), "complete": report.complete, "profile": "",
            "start_ns": min(times, default=0), "end_ns": max(times, default=0),
            "messages": len(messages), "read": report.summary(),
            "channels": [{"topic": k, "messages": n, "schema": schemas.get(k, ("",))[0],
                          "schema_encoding": "", "message_encoding": ""}
                         for k, n in sorted(counts.items())],
            "metadata": {}}


def _merged(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """One flight of a recording's parts (rotated files, or a restarted recorder's next
    parts): counts summed per topic, the span from the first message to the last, complete
    when every part is, the metadata of the first part."""
    if len(parts) == 1:
        return {**parts[0], "files": [parts[0]["file"]]}
    channels: dict[str, dict[str, Any]] = {}
    for part in parts:
        for ch in part["channels"]:
            merged = channels.setdefault(ch["topic"], {**ch, "messages": 0})
            merged["messages"] += ch["messages"]
            for field in ("schema", "schema_encoding", "message_encoding"):
                merged[field] = merged[field] or ch[field]
    with_messages = [p for p in parts if p["messages"]] or parts
    out = {"file": parts[0]["file"], "files": [p["file"] for p in parts],
           "complete": all(p["complete"] for p in parts), "profile": parts[0]["profile"],
           "start_ns": min(p["start_ns"] for p in with_messages),
           "end_ns": max(p["end_ns"] for p in with_messages),
           "messages": sum(p["messages"] for p in parts),
           "channels": [channels[t] for t in sorted(channels)],
           "metadata": parts[0]["metadata"]}
    unread = [f"{p['file']}: {p['read']}" for p in parts if not p["complete"]]
    if unread:
        out["read"] = "; ".join(unread)
    return out


def info(path: str | Path) -> dict[str, Any]:
    """The contents of a recording, all its parts as one flight (module docstring);
    mcap_io.NotMcapError for another file."""
    files = mcap_io.recording_files(path)
    out = _merged([_from_summary(f) or _by_reading(f) for f in files])
    duration = max(out["end_ns"] - out["start_ns"], 0) * 1e-9
    out["duration_s"] = round(duration, 3)
    for ch in out["channels"]:
        ch["rate_hz"] = round(ch["messages"] / duration, 2) if duration > 0 else None
    return out


def text(summary: dict[str, Any]) -> str:
    """The summary as a table for a terminal."""
    files = summary.get("files", [summary["file"]])
    parts = f" in {len(files)} parts" if len(files) > 1 else ""
    lines = [f"{summary['file']}{parts}: {summary['messages']} messages on "
             f"{len(summary['channels'])} channels over {summary['duration_s']:g} s"
             + ("" if summary["complete"] else f" (truncated: {summary.get('read', '')})"),
             f"profile: {summary['profile'] or '(none)'}"]
    if len(files) > 1:
        lines.append("parts: " + ", ".join(Path(f).name for f in files))
    for name, values in summary["metadata"].items():
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in values.items()))
    width = max([len(c["topic"]) for c in summary["channels"]] + [5])
    lines.append(f"{'topic':<{width}}  {'messages':>8}  {'rate Hz':>8}  schema")
    for c in summary["channels"]:
        rate = "-" if c["rate_hz"] is None else f"{c['rate_hz']:.2f}"
        encodings = f"{c['schema_encoding'] or '?'}/{c['message_encoding'] or '?'}"
        lines.append(f"{c['topic']:<{width}}  {c['messages']:>8}  {rate:>8}  "
                     f"{c['schema']} ({encodings})")
    return "\n".join(lines)


def main(args) -> int:
    try:
        summary = info(args.file)
    except (FileNotFoundError, ValueError) as exc:    # mcap_io.NotMcapError among them
        print(f"activeteleop info: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2) if args.json else text(summary))
    return 0
