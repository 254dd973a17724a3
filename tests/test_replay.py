"""Replay of MCAP recordings: onto Zenoh with their timing, and offline into the estimator."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from support import RAW_KEY, bus_messages

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.recorder.recorder import McapRecorder
from activeteleop.tools.lockstep.recording import record_lockstep_run
from activeteleop.tools.recording import mcap_io, replay

ROOT = Path(__file__).resolve().parents[1]
V = "uav1"


def _write(path: Path, msgs, step_ns: int = 1_000_000, **kwargs) -> None:
    rec = McapRecorder(path, **kwargs)
    for i, (key, payload) in enumerate(msgs):
        rec.write(key, payload, log_time_ns=10_000 + i * step_ns, sequence=i)
    rec.close()


# ---- units -----------------------------------------------------------------------------------

def test_remap_and_key_filter():
    remaps = replay.parse_remap(["activeteleop/v1/uav1=activeteleop/v1/uav2/", "a=b"])
    assert remaps == [("activeteleop/v1/uav1", "activeteleop/v1/uav2"), ("a", "b")]
    assert replay.remap_key("activeteleop/v1/uav1/master/command", remaps) == \
        "activeteleop/v1/uav2/master/command"
    assert replay.remap_key("activeteleop/v1/uav10/x", remaps) == "activeteleop/v1/uav10/x"
    assert replay.remap_key("a", remaps) == "b"
    with pytest.raises(ValueError):
        replay.parse_remap(["nothing"])
    keep = replay.KeyFilter(["activeteleop/v1/*/uav-sim/**", "someone/**"])
    assert keep("activeteleop/v1/uav1/uav-sim/camera/image")
    assert keep(RAW_KEY)
    assert not keep("activeteleop/v1/uav1/master/command")
    assert replay.KeyFilter(None)("anything/at/all")


def test_bus_seconds_are_the_lockstep_clock():
    for now_ns in range(0, 20_000_000_000, 1_000_000):
        t = now_ns / 1_000_000_000
        assert messages.seconds(messages.nanoseconds(t)) == t


# ---- online: a replay process over loopback Zenoh -----------------------------------------

def _env(endpoint: str) -> dict[str, str]:
    from activeteleop.services.runtime import zenoh_config

    env = dict(os.environ, **{zenoh_config.ENV_CONNECT: endpoint,
                              zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                              zenoh_config.ENV_VEHICLE: V, "ACTIVETELEOP_LOG": "warning"})
    env.pop(zenoh_config.ENV_CONFIG, None)
    return env


def _replay_into_subscriber(path: Path, extra: list[str], expect: int,
                            timeout_s: float = 40.0):
    from activeteleop.services.runtime import zenoh_config

    endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    got: list[tuple[str, bytes, str, float]] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding),
                        time.monotonic()))

    # one subscriber: its callbacks run in arrival order (two could interleave)
    subs = [session.declare_subscriber("**", on_sample)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "activeteleop", "replay", str(path), "--wait", "10", *extra],
        cwd=ROOT, env=_env(endpoint), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with lock:
                if len(got) >= expect:
                    break
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for sub in subs:
            sub.undeclare()
        session.close()
    assert proc.returncode == 0, stderr.decode()[-2000:]
    with lock:
        return list(got), stdout.decode()


def test_record_then_replay_gives_back_every_message_same_bytes_key_and_order(tmp_path):
    msgs = bus_messages(300)
    path = tmp_path / "run.mcap"
    _write(path, msgs, step_ns=5_000_000, chunk_size=4096)  # 1.5 s of recording
    got, stdout = _replay_into_subscriber(path, ["--rate", "5"], expect=len(msgs))
    assert "published 300 messages" in stdout
    assert [(k, p) for k, p, _, _ in got] == msgs       # every one, same bytes, key, order
    typed = [e for k, _, e, _ in got if k != RAW_KEY]
    assert typed[0] == codec.ENCODING_PREFIX + "activeteleop.v1.VelocityCommand"
    span = got[-1][3] - got[0][3]                        # timing: 1.495 s / 5 = 0.3 s
    assert 0.2 < span < 2.0


def test_replay_filters_keys_skips_the_start_and_remaps(tmp_path):
    msgs = bus_messages(120)
    path = tmp_path / "run.mcap"
    _write(path, msgs, step_ns=1_000_000)
    prefix = f"activeteleop/v1/{V}"
    got, _ = _replay_into_subscriber(
        path, ["--rate", "10", "--keys", f"{prefix}/uav-sim/**", "--start-offset", "0.06",
               "--remap", f"{prefix}=activeteleop/v1/uav2", "--quiet"], expect=1)
    # log times 0, 1, ... ms: the first 60 messages are skipped
    want = [(k.replace(prefix, "activeteleop/v1/uav2"), p) for k, p in msgs[60:]
            if "/uav-sim/" in k]
    assert [(k, p) for k, p, _, _ in got] == want and want


# ---- offline: determinism of a recorded lockstep run ------------------------------------------

def test_recorded_lockstep_run_replayed_offline_reproduces_the_estimates_exactly(tmp_path):
    rec_path, est_path = tmp_path / "inputs.mcap", tmp_path / "est.mcap"
    session, record = record_lockstep_run(rec_path)
    live = session.estimator
    assert len(live.map) == 8

    result = replay.replay_offline(rec_path, est_path, config=session.config.estimator)
    assert result.report.complete and result.drops == 0 and result.skipped_frames == 0
    assert result.frames == len(record.t) == 150
    assert result.inputs == {"velocity": 5000, "gps": 50, "bearings": 150, "command": 5000}
    assert np.array_equal(np.asarray(result.forces), np.asarray(record.f_a))
    node = result.node
    n = len(live.map)
    assert len(node.map) == n
    assert np.array_equal(node.map.ids[:n], live.map.ids[:n])
    assert np.array_equal(node.map.x[:n], live.map.x[:n])
    assert np.array_equal(node.map.P[:n], live.map.P[:n])
    assert np.array_equal(node.v_s, live.v_s)

    # the estimates file: a force per image (stamped with it) and a map per image
    got, report = mcap_io.read_messages(est_path)
    assert report.complete
    force_key, map_key = keys.key(V, "estimator", "force"), keys.key(V, "estimator", "map")
    forces = [codec.Decoder(codec.message_type_for_key(force_key))(m.payload)
              for m in got if m.key == force_key]
    assert np.array_equal([messages.vector(f.f_a_n) for f in forces], np.asarray(record.f_a))
    assert [f.header.stamp_ns for f in forces] == [messages.nanoseconds(t) for t in record.t]
    maps = [m for m in got if m.key == map_key]
    assert len(maps) == result.maps == 150
    last = messages.feature_map_arrays(
        codec.Decoder(codec.message_type_for_key(map_key))(maps[-1].payload))
    ids, positions, covariances = live.map.world_estimate()
    assert np.array_equal(last.ids, ids) and np.array_equal(last.positions, positions)
    assert np.array_equal(last.inverse_depth, live.map.x[:n, 3])

    # the command line does the same, and a map rate thins the maps
    out2 = tmp_path / "est2.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "activeteleop", "replay", str(rec_path), "--offline", "--out",
         str(out2), "--map-hz", "2"], cwd=ROOT, capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    assert b"150 frames" in proc.stdout
    got2, _ = mcap_io.read_messages(out2)
    assert [m.payload for m in got2 if m.key == force_key] == \
        [m.payload for m in got if m.key == force_key]
    assert len([m for m in got2 if m.key == map_key]) == 10


# ---- truncated recordings ------------------------------------------------------------------

def _inputs(n: int) -> list[tuple[str, bytes]]:
    st = codec.HeaderStamper("sim")
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        t = (i + 1) * 1_000_000
        out.append((keys.key(V, "uav-sim", "velocity"), codec.encode(
            messages.velocity_measurement(st.header(t), [0.5, 0.0, 0.0], 0.01))))
        if i % 10 == 0:
            out.append((keys.key(V, "uav-sim", "gps"), codec.encode(
                messages.gps_fix(st.header(t), [0.5 * t * 1e-9, 0.0, 10.0], 0.25))))
        if i % 33 == 0:
            s = rng.normal(size=(4, 3)) * 0.2 + [0.0, 0.0, 1.0]
            s /= np.linalg.norm(s, axis=1, keepdims=True)
            out.append((keys.key(V, "vision", "bearings"), codec.encode(
                messages.bearings(st.header(t), [0, 1, 2, 3], s))))
    return out


def _truncated(tmp_path: Path) -> Path:
    from mcap.reader import make_reader

    whole = tmp_path / "whole.mcap"
    _write(whole, _inputs(2000), chunk_size=4096)
    with open(whole, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 4
    start, length = chunks[-2].chunk_start_offset, chunks[-2].chunk_length
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: start + length // 2])
    return cut


def test_truncated_recording_replays_what_was_recovered_and_says_so(tmp_path):
    cut = _truncated(tmp_path)
    _, report = mcap_io.read_messages(cut)
    assert not report.complete and report.messages > 0

    result = replay.replay_offline(cut, tmp_path / "est.mcap")
    assert not result.report.complete and result.report.messages == report.messages
    assert result.frames > 10 and len(result.node.map) == 4

    offline = subprocess.run(
        [sys.executable, "-m", "activeteleop", "replay", str(cut), "--offline", "--out",
         str(tmp_path / "est2.mcap")], cwd=ROOT, capture_output=True, timeout=60)
    online = subprocess.run(
        [sys.executable, "-m", "activeteleop", "replay", str(cut), "--rate", "1000",
         "--wait", "0"], cwd=ROOT, capture_output=True, timeout=60,
        env=_env("tcp/127.0.0.1:1"))  # nobody there: publishes into the void
    for proc in (offline, online):
        assert proc.returncode == 0, proc.stderr.decode()[-2000:]
        out = proc.stdout.decode()
        assert "truncated" in out and f"{report.messages} messages" in out
        assert "Traceback" not in proc.stderr.decode()
    assert f"published {report.messages} messages" in online.stdout.decode()


# ---- into a fresh service ------------------------------------------------------------------

def test_replay_into_a_fresh_estimator_at_2x_reproduces_the_offline_estimates(tmp_path):
    """deploy/replay-estimator.toml as real processes: the recorded inputs of a lockstep run
    (1 kHz velocity and commands, 30 Hz images), replayed at 2x, give the fresh estimator
    exactly the maps of the offline replay at the same image stamps (its InputBuffer puts the
    keys back in stamp order); the old estimator's outputs are not replayed."""
    from activeteleop.tools.recording import replay_into

    lockstep = tmp_path / "lockstep.mcap"
    _, record = record_lockstep_run(lockstep)
    flight = tmp_path / "flight.mcap"
    got, _ = mcap_io.read_messages(lockstep)
    old = codec.HeaderStamper("old-estimator")
    force_key, map_key = keys.key(V, "estimator", "force"), keys.key(V, "estimator", "map")
    with McapRecorder(flight) as rec:
        for i, m in enumerate(got):
            rec.write(m.key, m.payload, m.log_time_ns, sequence=i)
            if m.key.endswith("vision/bearings"):
                rec.write(force_key, codec.encode(messages.assistive_force(
                    old.header(m.log_time_ns), [9.0, 9.0], [1.0, 1.0], 1)), m.log_time_ns)
    lines: list[str] = []
    res = replay_into.replay_into(flight, "estimator", tmp_path / "out", rate=2.0,
                                  progress=False, echo=lines.append)
    assert res.code == 0, "\n".join(lines[-30:])
    assert res.published == len(got)          # every input, none of the old forces
    assert res.recording == [tmp_path / "out" / "recording.mcap"]
    new, report = mcap_io.read_messages(res.recording[0])
    assert report.complete
    forces = [codec.Decoder(pb.AssistiveForce)(m.payload) for m in new if m.key == force_key]
    assert all(f.header.source != "old-estimator" for f in forces)
    bearing_stamps = [messages.nanoseconds(t) for t in record.t]
    assert [f.header.stamp_ns for f in forces] == bearing_stamps   # every image, in order
    maps = [codec.Decoder(pb.FeatureMap)(m.payload) for m in new if m.key == map_key]
    assert len(maps) >= 2 and {m.header.stamp_ns for m in maps} <= set(bearing_stamps)

    offline = replay.replay_offline(flight, tmp_path / "offline.mcap")
    est, _ = mcap_io.read_messages(offline.out_files[0])
    offline_maps = {d.header.stamp_ns: d for d in (codec.Decoder(pb.FeatureMap)(m.payload)
                                                    for m in est if m.key == map_key)}
    for fresh in maps:
        a = messages.feature_map_arrays(fresh)
        b = messages.feature_map_arrays(offline_maps[fresh.header.stamp_ns])
        assert np.array_equal(a.ids, b.ids)
        assert np.array_equal(a.inverse_depth, b.inverse_depth)
        assert np.array_equal(a.positions, b.positions), np.abs(a.positions - b.positions).max()
    log = (tmp_path / "out" / "logs" / "estimator.log").read_text()
    print(f"{len(maps)} maps equal to the offline replay's; " + log.splitlines()[-1][-160:])
