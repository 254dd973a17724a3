"""deploy/fleet.toml as real processes over Zenoh on 127.0.0.1, started by the launcher: three
UAVs, each with its simulator, vision and estimator, the group and map services and one master
(issue 16). One stack for the module (without its recorder, and with uav2's estimator restarted
only after 10 minutes), in two phases:

1. every vehicle's keys flow, the group force reaches the master and the fleet's map holds
   every vehicle's features;
2. uav2's estimator killed: uav1 and uav3 keep flying the group's commands, the group force
   goes on from their estimators, and the fleet's map keeps uav2's features, flagged stale.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from support import launched_stack

from activeteleop.protocol import codec, keys, messages

ROOT = Path(__file__).resolve().parents[1]
VEHICLES = ("uav1", "uav2", "uav3")
WATCHED = [(v, "uav-sim", "state") for v in VEHICLES] + \
    [(v, "vision", "bearings") for v in VEHICLES] + \
    [(v, "estimator", "force") for v in VEHICLES] + \
    [(v, "estimator", "map") for v in VEHICLES] + \
    [(v, "master", "command") for v in VEHICLES] + \
    [(keys.FLEET, "master", "state"), (keys.FLEET, "group", "force"),
     (keys.FLEET, "map", "world")]


class FleetBus:
    """Every decoded message of the watched keys with its arrival time."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.log: dict[str, list[tuple[float, object]]] = {}
        self.subs = [self._sub(session, keys.key(*k)) for k in WATCHED]

    def _sub(self, session: zenoh.Session, key: str):
        decoder = codec.decoder_for_key(key)

        def on_sample(sample: zenoh.Sample) -> None:
            msg = decoder(sample.payload, key=key)
            if msg is not None:
                with self.lock:
                    self.log.setdefault(key, []).append((time.monotonic(), msg))

        return session.declare_subscriber(key, on_sample)

    def since(self, vehicle: str, service: str, topic: str, t0: float = 0.0) -> list:
        with self.lock:
            return [m for t, m in self.log.get(keys.key(vehicle, service, topic), [])
                    if t >= t0]

    def wait_for(self, predicate, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            result = predicate()
            if result:
                return result
            time.sleep(0.05)
        return None


@pytest.fixture(scope="module")
def fleet_stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fleet")
    text = (ROOT / "deploy" / "fleet.toml").read_text()
    recorder = text.index("# The whole bus to {out}/recording.mcap")
    text = text[:recorder]
    estimator_2 = text.index("[services.estimator-2]")
    restart = text.index('restart = "on-failure"', estimator_2)
    # a failure of a service that is never restarted stops the stack: restart it, but late
    text = text[:restart] + 'restart = "on-failure"\nbackoff = { initial_s = 600.0, ' \
        'max_s = 600.0 }' + text[restart + len('restart = "on-failure"'):]
    text = text.replace("{stack_dir}", str(ROOT / "deploy"))
    path = tmp / "fleet.toml"
    path.write_text(text)
    with launched_stack(path, tmp / "out", 150.0, stop_timeout_s=40.0) as (sup, session, lines,
                                                                          _):
        bus = FleetBus(session)
        ok = bus.wait_for(lambda: bus.since(keys.FLEET, "master", "state"), 60.0)
        assert ok, "no MasterState within 60 s:\n" + "\n".join(lines[-40:])
        yield sup, bus, lines


def _fleet_maps_with_all(bus: FleetBus, t0: float = 0.0) -> list:
    return [m for m in bus.since(keys.FLEET, "map", "world", t0)
            if list(m.vehicles) == list(VEHICLES) and len(m.feature_ids) > 0]


def test_every_vehicle_flows_and_the_maps_merge(fleet_stack) -> None:
    sup, bus, lines = fleet_stack
    for key in WATCHED:
        got = bus.wait_for(lambda key=key: bus.since(*key), 30.0)
        assert got, f"nothing on {keys.key(*key)}:\n" + "\n".join(lines[-30:])
    fresh = bus.wait_for(lambda: [m for m in bus.since(keys.FLEET, "master", "state")
                                  if m.force_fresh], 10.0)
    assert fresh, "the group force never reached the master"
    merged = bus.wait_for(lambda: _fleet_maps_with_all(bus), 20.0)
    assert merged, "no fleet map of the three vehicles"
    arrays = messages.fleet_map_arrays(merged[-1])
    assert arrays.contributors.any(axis=0).all(), "a vehicle contributes no feature"
    # the three UAVs hold their slots 24 m apart along north
    y = [messages.vector(bus.since(v, "uav-sim", "state")[-1].position_m)[1] for v in VEHICLES]
    np.testing.assert_allclose(np.diff(y), [24.0, 24.0], atol=1.0)


def test_killing_one_estimator_leaves_the_others_flying_and_the_map_intact(fleet_stack) -> None:
    sup, bus, lines = fleet_stack
    before = _fleet_maps_with_all(bus)[-1]
    uav2_features = set(messages.fleet_map_arrays(before).ids[
        messages.fleet_map_arrays(before).contributors[:, 1]].tolist())
    assert uav2_features
    os.kill(sup.pids["estimator-2"][-1], signal.SIGKILL)
    t_kill = time.monotonic()
    time.sleep(7.0)          # beyond the map service's stale_after_s (5 s)
    for v in ("uav1", "uav3"):
        forces = bus.since(v, "estimator", "force", t_kill + 1.0)
        assert len(forces) > 30, f"{v}'s estimator stopped too"
        commands = bus.since(v, "master", "command", t_kill + 1.0)
        assert len(commands) > 300, f"{v} gets no commands"   # 100 Hz for 6 s
        speeds = [np.linalg.norm(messages.vector(m.velocity_mps))
                  for m in bus.since(v, "uav-sim", "state", t_kill + 1.0)]
        assert max(speeds) > 0.05, f"{v} stopped flying"
    assert not bus.since("uav2", "estimator", "force", t_kill + 1.0)
    group = bus.since(keys.FLEET, "group", "force", t_kill + 1.0)
    assert len(group) > 60, "the group force stopped"
    latest = messages.fleet_map_arrays(_fleet_maps_with_all(bus, t_kill + 6.0)[-1])
    assert latest.stale.tolist() == [False, True, False]
    kept = set(latest.ids[latest.contributors[:, 1]].tolist())
    assert uav2_features <= kept, "uav2's features left the fleet's map"
    assert sup.restart_counts.get("estimator-2", 0) <= 1      # scheduled in 600 s
    assert len(sup.pids["estimator-2"]) == 1
