"""The whole stack as real processes over Zenoh on 127.0.0.1, started by the launcher.

One stack (a copy of deploy/sim.toml whose master restarts only after a long back-off, so
that killing it leaves the UAV without commands for the rest of the module) runs for the whole
module; the tests run in file order, each a phase of one session:

1. the estimates converge and the force reaches the master;
2. killing the estimator: the master's force is zero within 250 ms, the launcher restarts the
   estimator and it rebuilds its map;
3. killing the master: the UAV hovers within 600 ms;
4. random and truncated payloads on every key: no service dies, the drop counters rise, the
   UAV does not move;
5. the stack stopped, its recorder's file (deploy/sim.toml records the bus) reads back with the
   mcap library's reader, and every channel decodes with its own embedded schema.

Ground truth: the uav-sim's features are rebuilt from its default settings (same seed).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from google.protobuf.message import DecodeError
from mcap.reader import make_reader
from support import embedded_message_class, launched_stack

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.uav_sim.service import UavSimSettings, features

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = "uav1"
RUN_S = 22.0
#: bus time at which test_garbage_on_every_key_is_dropped began
GARBAGE_FROM_NS: list[int] = []


class Bus:
    """What the test sees on the bus: every decoded message with its arrival time."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.lock = threading.Lock()
        self.log: dict[str, list[tuple[float, object]]] = {}
        self.subs = []
        for (service, topic), mtype in codec.TOPIC_TYPES.items():
            if topic == "camera/image":
                continue
            self._sub(keys.key(VEHICLE, service, topic), mtype)
        for service in keys.TOPICS:
            self._sub(keys.key(VEHICLE, service, keys.STATUS_TOPIC), pb.ServiceStatus)

    def _sub(self, key: str, mtype) -> None:
        decoder = codec.Decoder(mtype)

        def on_sample(sample: zenoh.Sample) -> None:
            msg = decoder(sample.payload, key=key)
            if msg is not None:
                with self.lock:
                    self.log.setdefault(key, []).append((time.monotonic(), msg))

        self.subs.append(self.session.declare_subscriber(key, on_sample))

    def since(self, service: str, topic: str, t0: float = 0.0) -> list[tuple[float, object]]:
        with self.lock:
            return [e for e in self.log.get(keys.key(VEHICLE, service, topic), []) if e[0] >= t0]

    def wait_for(self, predicate, timeout_s: float, poll_s: float = 0.01):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            result = predicate()
            if result:
                return result
            time.sleep(poll_s)
        return None


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stack")
    text = (ROOT / "deploy" / "sim.toml").read_text()
    master = ('[services.master]\ncommand = "{python} -m activeteleop run master"\n'
              'depends_on = ["uav-sim", "estimator"]\nrestart = "on-failure"')
    assert master in text
    text = text.replace(master, master + "\nbackoff = { initial_s = 600.0, max_s = 600.0 }")
    path = tmp / "sim.toml"
    path.write_text(text)
    with launched_stack(path, tmp / "out", 120.0) as (sup, session, lines, stop):
        bus = Bus(session)
        ok = bus.wait_for(lambda: bus.since("master", "state"), 30.0)
        assert ok, "no MasterState within 30 s:\n" + "\n".join(lines[-40:])
        yield sup, bus, lines, stop, tmp / "out"


def _chi_error(bus: Bus, fmap: pb.FeatureMap, truth: np.ndarray) -> float:
    """sum over the tracked features of |chi_hat - chi_true|, chi_true from the UAV state
    closest in stamp to the map."""
    states = bus.since("uav-sim", "state")
    stamps = np.array([m.header.stamp_ns for _, m in states])
    state = states[int(np.argmin(np.abs(stamps - fmap.header.stamp_ns)))][1]
    position = messages.vector(state.position_m)
    arrays = messages.feature_map_arrays(fmap)
    ids = arrays.ids[arrays.tracked]
    chi_true = 1.0 / np.linalg.norm(truth[ids] - position, axis=1)
    return float(np.abs(arrays.inverse_depth[arrays.tracked] - chi_true).sum()), ids.size


def test_estimates_converge_and_force_reaches_master(stack):
    sup, bus, lines, *_ = stack
    truth = features(UavSimSettings())
    time.sleep(RUN_S)
    maps = [m for _, m in bus.since("estimator", "map")]
    assert len(maps) >= 10, "too few FeatureMap messages"
    first_err, first_n = _chi_error(bus, maps[0], truth)
    last = [_chi_error(bus, m, truth) for m in maps[-3:]]
    last_err = float(np.mean([e for e, _ in last]))
    print(f"chi_tot: {first_err:.4f} 1/m over {first_n} features -> {last_err:.4f} 1/m over "
          f"{last[-1][1]} ({len(maps)} maps)")
    # per-feature errors, so a map that grows does not hide convergence
    assert last_err / max(last[-1][1], 1) <= 0.5 * first_err / max(first_n, 1)
    positions = messages.feature_map_arrays(maps[-1])
    err = np.linalg.norm(positions.positions - truth[positions.ids], axis=1)
    print(f"map position error: median {np.median(err):.2f} m over {err.size} features")
    f_m = np.array([m.f_m[:2] for _, m in bus.since("master", "state")])
    assert np.linalg.norm(f_m, axis=1).max() > 1e-3, "no force reached the master"
    forces = bus.since("estimator", "force")
    span = forces[-1][0] - forces[0][0]
    print(f"force messages: {len(forces) / span:.1f} Hz; commands: "
          f"{len(bus.since('master', 'command')) / span:.1f} Hz; velocity samples "
          f"{len(bus.since('uav-sim', 'velocity')) / span:.1f} Hz")


def test_killing_estimator_zeroes_force_and_launcher_restarts_it(stack):
    sup, bus, lines, *_ = stack
    assert bus.wait_for(lambda: any(m.force_fresh for _, m in bus.since(
        "master", "state", time.monotonic() - 0.2)), 5.0), "the master has no fresh force"
    pid = sup.pids["estimator"][-1]
    t_kill = time.monotonic()
    t_kill_ns = time.time_ns()
    os.kill(pid, signal.SIGKILL)

    def zeroed():  # the master's own stamps, so that delivery to the test does not count
        return [m.header.stamp_ns for _, m in bus.since("master", "state", t_kill)
                if not m.force_fresh and not any(m.f_m)]

    zero = bus.wait_for(zeroed, 2.0)
    assert zero, "the master's force did not go to zero"
    zero_s = (min(zero) - t_kill_ns) * 1e-9
    print(f"force zero {1e3 * zero_s:.0f} ms after killing the estimator")
    # one MasterState every 20 ms: the state that shows it may come up to 20 ms later
    assert zero_s <= 0.25 + 0.02
    restarted = bus.wait_for(lambda: len(sup.pids["estimator"]) >= 2, 10.0)
    assert restarted, "the estimator was not restarted:\n" + "\n".join(lines[-20:])
    assert sup.restart_counts.get("estimator") == 1

    def rebuilt():  # maps of the new process: its header sequence starts again at 0
        return [m for _, m in bus.since("estimator", "map", t_kill)
                if m.header.seq < 10 and len(m.feature_ids) > 0]

    assert bus.wait_for(rebuilt, 15.0), "the restarted estimator publishes no map"
    assert bus.wait_for(lambda: any(m.force_fresh for _, m in bus.since(
        "master", "state", time.monotonic() - 0.2)), 5.0), "no force after the restart"
    print(f"estimator back: map of {len(rebuilt()[-1].feature_ids)} features "
          f"{time.monotonic() - t_kill:.1f} s after the kill")


def test_killing_master_makes_uav_hover(stack):
    sup, bus, lines, *_ = stack
    moving = bus.wait_for(lambda: [m for _, m in bus.since("uav-sim", "state",
                                                          time.monotonic() - 0.1)
                                   if m.mode == pb.FLIGHT_MODE_VELOCITY], 5.0)
    assert moving, "the UAV is not flying on the master's commands"
    pid = sup.pids["master"][-1]
    t_kill = time.monotonic()
    t_kill_ns = time.time_ns()
    os.kill(pid, signal.SIGKILL)

    def hovering():  # (receipt time, the UAV's own stamp)
        return [(t, m.header.stamp_ns) for t, m in bus.since("uav-sim", "state", t_kill)
                if m.mode == pb.FLIGHT_MODE_HOVER and m.velocity_mps.x == m.velocity_mps.y == 0]

    hover = bus.wait_for(hovering, 2.0)
    assert hover, "the UAV did not hover"
    hover_s = (hover[0][1] - t_kill_ns) * 1e-9
    print(f"hover {1e3 * hover_s:.0f} ms after killing the master")
    assert hover_s <= 0.6
    time.sleep(0.3)
    later = bus.since("uav-sim", "state", hover[0][0] + 0.01)
    assert all(m.mode == pb.FLIGHT_MODE_HOVER for _, m in later)


def test_garbage_on_every_key_is_dropped(stack):
    sup, bus, lines, *_ = stack
    GARBAGE_FROM_NS.append(time.time_ns())
    rng = np.random.default_rng(3)
    pids = {name: list(p) for name, p in sup.pids.items()}
    t0 = time.monotonic()
    start = bus.since("uav-sim", "state", t0 - 0.2)[-1][1]
    good = codec.encode(messages.velocity_command(
        pb.Header(stamp_ns=time.time_ns(), seq=0, source="test"), [3.0, 0.0]))
    targets = [keys.key(VEHICLE, s, t) for (s, t) in codec.TOPIC_TYPES]
    pubs = [bus.session.declare_publisher(k) for k in targets]
    for _ in range(40):
        for pub in pubs:
            pub.put(rng.bytes(int(rng.integers(0, 300))))
            pub.put(good[: int(rng.integers(1, len(good)))])  # truncated command
            pub.put(b"")
        time.sleep(0.02)
    for pub in pubs:
        pub.undeclare()
    time.sleep(1.5)  # one ServiceStatus period
    states = [m for _, m in bus.since("uav-sim", "state", t0)]
    assert states and all(m.mode == pb.FLIGHT_MODE_HOVER for m in states)
    moved = max(np.linalg.norm(messages.vector(m.position_m) - messages.vector(start.position_m))
                for m in states)
    assert moved == 0.0
    for service in ("uav-sim", "vision", "estimator"):
        status = bus.since(service, keys.STATUS_TOPIC, t0 + 1.0)
        assert status, f"no ServiceStatus from {service}"
        drops = sum(status[-1][1].drops_by_key.values())
        print(f"{service}: {drops} drops")
        assert drops > 0
    assert {n: list(p) for n, p in sup.pids.items()} == pids, "a service restarted"
    assert sup.stop_reason is None


def test_the_recording_reads_back_and_every_channel_decodes_with_its_schema(stack):
    sup, _, lines, stop, out = stack
    stop()
    path = out / "recording.mcap"
    assert path.is_file(), "\n".join(lines[-30:])
    garbage_from = GARBAGE_FROM_NS[0] if GARBAGE_FROM_NS else None
    classes: dict[int, object] = {}
    decoded: dict[str, int] = {}
    undecodable_after_garbage = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        for schema, channel, message in reader.iter_messages():
            before_garbage = garbage_from is None or message.log_time < garbage_from
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                json.loads(message.data)
            else:
                assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
                cls = classes.get(schema.id)
                if cls is None:
                    cls = classes[schema.id] = embedded_message_class(schema.name, schema.data)
                try:
                    msg = cls.FromString(message.data)
                    ok = not channel.topic.startswith(keys.PREFIX) or msg.header.source != ""
                except DecodeError:
                    ok = False
                if before_garbage or channel.topic.startswith("/"):
                    assert ok, f"{channel.topic}: a message does not decode"
                elif not ok:
                    undecodable_after_garbage += 1
                    continue
            decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
    # what the sim stack publishes (the master's device-force only answers an external
    # master's DeviceState; the garbage test's random bytes on it decode only by chance)
    bus_topics = {keys.key(VEHICLE, s, t) for (s, t) in codec.TOPIC_TYPES
                  if s in ("uav-sim", "vision", "estimator", "master")
                  and (s, t) != ("master", "device-force")}
    foxglove = {"/tf", "/uav1/scene", "/uav1/camera/image", "/uav1/camera/calibration",
                "/uav1/estimation"}
    assert bus_topics | foxglove <= set(decoded), sorted(set(decoded))
    statuses = {keys.key(VEHICLE, s, keys.STATUS_TOPIC) for s in
                ("uav-sim", "vision", "estimator", "master", "recorder")}
    assert statuses <= set(decoded)
    # the garbage of phase 4 was recorded as it was on the bus, not cleaned up
    assert undecodable_after_garbage > 0
    print({k: v for k, v in sorted(decoded.items())})
