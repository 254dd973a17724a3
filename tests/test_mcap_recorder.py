"""MCAP recording (services.recorder) and reading back (tools.mcap_io)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import zenoh
from support import RAW_KEY, bus_messages, embedded_message_class

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.recorder.recorder import RAW_ENCODING, McapRecorder, part_path
from activeteleop.tools.recording import mcap_io

ROOT = Path(__file__).resolve().parents[1]
V = "uav1"


def _write(path: Path, msgs, **kwargs) -> McapRecorder:
    rec = McapRecorder(path, **kwargs)
    for i, (key, payload) in enumerate(msgs):
        rec.write(key, payload, log_time_ns=1_000 + i, publish_time_ns=2_000 + i, sequence=i)
    rec.close()
    return rec


def test_round_trip_keeps_bytes_keys_order_and_embeds_decodable_schemas(tmp_path):
    msgs = bus_messages(120)
    path = tmp_path / "run.mcap"
    rec = _write(path, msgs, chunk_size=4096)
    assert rec.files == [path] and rec.messages == 120

    got, report = mcap_io.read_messages(path)
    assert report.complete and report.messages == 120
    assert report.bytes == sum(len(p) for _, p in msgs)
    assert [(m.key, m.payload) for m in got] == msgs
    assert [m.log_time_ns for m in got] == [1_000 + i for i in range(120)]
    assert [m.sequence for m in got] == list(range(120))
    assert [m.publish_time_ns for m in got] == [2_000 + i for i in range(120)]

    schemas = mcap_io.channel_schemas(path)
    assert set(schemas) == {k for k, _ in msgs}
    assert schemas[RAW_KEY] == ("", "", b"")
    for m in got:
        if m.key == RAW_KEY:
            assert m.message_encoding == RAW_ENCODING and m.schema_name == ""
            continue
        name, encoding, data = schemas[m.key]
        mtype = codec.message_type_for_key(m.key)
        assert (name, encoding, m.message_encoding) == (
            mtype.DESCRIPTOR.full_name, "protobuf", "protobuf")
        decoded = embedded_message_class(name, data).FromString(m.payload)
        assert decoded.SerializeToString(deterministic=True) == m.payload
        assert decoded.header.source  # a real message, not an empty parse


def test_mcap_library_reads_it_with_its_own_reader(tmp_path):
    from mcap.reader import make_reader

    msgs = bus_messages(30)
    path = tmp_path / "lib.mcap"
    _write(path, msgs)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 30
        assert summary.chunk_indexes and all(c.compression == "zstd"
                                             for c in summary.chunk_indexes)
        topics = [ch.topic for _, ch, _ in reader.iter_messages()]
    assert topics == [k for k, _ in msgs]


def test_rotation_by_size_splits_into_complete_files(tmp_path):
    rng = np.random.default_rng(1)
    msgs = [(keys.key(V, "uav-sim", "camera/image") if i % 2 else RAW_KEY,
             rng.bytes(2000)) for i in range(200)]
    path = tmp_path / "big.mcap"
    rec = _write(path, msgs, chunk_size=8192, max_bytes=50_000)
    assert len(rec.files) >= 4
    assert rec.files == [part_path(path, i) for i in range(len(rec.files))]
    assert not path.exists()
    assert mcap_io.recording_files(path) == rec.files
    got, report = mcap_io.read_messages(path)
    assert report.complete and len(report.files) == len(rec.files)
    assert [(m.key, m.payload) for m in got] == msgs
    for f in rec.files[:-1]:  # overshoot by at most about one compressed chunk
        assert f.stat().st_size < 50_000 + 2 * 8192 + 4096


def test_rotation_by_duration(tmp_path):
    path = tmp_path / "d.mcap"
    rec = McapRecorder(path, max_duration_s=1.0)
    for i in range(50):  # 0.1 s apart: 5 s -> 5 files of 10 messages
        rec.write(RAW_KEY, b"x%d" % i, log_time_ns=i * 100_000_000)
    rec.close()
    assert len(rec.files) == 5
    counts = [len(mcap_io.read_messages([f])[0]) for f in rec.files]
    assert counts == [10] * 5


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


def test_truncated_file_is_read_up_to_its_last_complete_chunk(tmp_path):
    msgs = bus_messages(300)
    path = tmp_path / "whole.mcap"
    _write(path, msgs, chunk_size=2048)
    chunks = _chunk_offsets(path)
    assert len(chunks) >= 4
    start, length = chunks[-2]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: start + length // 2])  # in the middle of the last-but-one chunk

    got, report = mcap_io.read_messages(cut)  # must not raise
    assert not report.complete and report.truncated == [str(cut)]
    assert report.recovered_chunks == len(chunks) - 2
    assert 0 < report.messages == len(got) < 300
    assert [(m.key, m.payload) for m in got] == msgs[: len(got)]
    assert report.bytes == sum(len(p) for _, p in msgs[: len(got)])
    assert report.stopped_at[str(cut)] == start
    assert "truncated" in report.summary() and str(report.messages) in report.summary()

    # every cut point reads without raising, and gives a prefix of the messages
    for size in range(0, len(data), max(1, len(data) // 97)):
        cut.write_bytes(data[:size])
        got, report = mcap_io.read_messages(cut)
        assert [(m.key, m.payload) for m in got] == msgs[: len(got)]


_KILLED_WRITER = """
import os, sys
from activeteleop.services.recorder.recorder import McapRecorder
rec = McapRecorder(sys.argv[1], chunk_size=1024)
for i in range(100000):
    rec.write("someone/else/blob", b"%08d" % i * 16, log_time_ns=i)
    if i == 5000:
        print("ready", flush=True)
        sys.stdin.readline()
"""


def test_writer_killed_with_sigkill_leaves_a_readable_prefix(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path)], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    got, report = mcap_io.read_messages(path)
    assert not report.complete and report.recovered_chunks > 10
    assert len(got) == report.messages > 1000
    assert [m.payload for m in got] == [b"%08d" % i * 16 for i in range(len(got))]


# ---- a real recorder process over loopback Zenoh ------------------------------------------

def _wait_alive(session, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    key = keys.liveliness_key(V, "recorder")
    while time.monotonic() < deadline:
        if list(session.liveliness().get(key, timeout=0.5)):
            return True
        time.sleep(0.1)
    return False


def test_recorder_process_records_the_bus_and_finishes_on_sigint(tmp_path):
    from activeteleop.services.runtime import zenoh_config

    port = zenoh_config.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    out = tmp_path / "live.mcap"
    env = dict(os.environ, **{zenoh_config.ENV_CONNECT: endpoint,
                              zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                              zenoh_config.ENV_VEHICLE: V, "ACTIVETELEOP_LOG": "warning"})
    env.pop(zenoh_config.ENV_CONFIG, None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "activeteleop", "record", "--out", str(out),
         "--keys", f"activeteleop/v1/{V}/estimator/**", RAW_KEY.rsplit("/", 1)[0] + "/**"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert _wait_alive(session, 20.0), "the recorder did not declare its liveliness token"
        force_key = keys.key(V, "estimator", "force")
        stamper = codec.HeaderStamper("test")
        pub = session.declare_publisher(force_key)
        raw = session.declare_publisher(RAW_KEY)
        sent = []
        for i in range(300):
            payload = codec.encode(messages.assistive_force(
                stamper.header(time.time_ns()), [i * 0.01, 0.0], [0.0, 0.0], i % 5))
            pub.put(payload, encoding=codec.encoding(pb.AssistiveForce))
            sent.append(payload)
            if i % 3 == 0:
                raw.put(b"raw%d" % i)
            time.sleep(0.002)
        # not recorded: outside the patterns
        session.put(keys.key(V, "master", "command"), b"ignored")
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        session.close()
    assert proc.returncode == 0, stderr.decode()[-2000:]
    assert b"recorder:" in stdout
    got, report = mcap_io.read_messages(out)
    assert report.complete
    forces = [m for m in got if m.key == force_key]
    assert [m.payload for m in forces] == sent  # every message, same bytes, same order
    assert [m.sequence for m in forces] == list(range(300))
    assert [m.payload for m in got if m.key == RAW_KEY] == [b"raw%d" % i
                                                           for i in range(0, 300, 3)]
    assert not [m for m in got if "master" in m.key]
    schemas = mcap_io.channel_schemas(out)
    name, _, data = schemas[force_key]
    assert embedded_message_class(name, data).FromString(forces[0].payload).header.source == "test"
    # the profile and what ran, as MCAP metadata (Foxglove and Lichtblick show it)
    from mcap.reader import make_reader

    with open(out, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "activeteleop"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["activeteleop"]["vehicle"] == V
    assert meta["activeteleop"]["version"].startswith("0.")
    assert json.loads(meta["recorder.settings"]["keys"]) == [
        f"activeteleop/v1/{V}/estimator/**", RAW_KEY.rsplit("/", 1)[0] + "/**"]


def test_an_existing_recording_is_never_overwritten(tmp_path):
    from activeteleop.services.recorder.service import unused_path

    path = tmp_path / "run.mcap"
    assert unused_path(path) == path
    path.write_bytes(b"first run")
    assert unused_path(path) == tmp_path / "run.1.mcap"
    (tmp_path / "run.1-0000.mcap").write_bytes(b"a rotated second run")
    assert unused_path(path) == tmp_path / "run.2.mcap"
    assert path.read_bytes() == b"first run"
