"""`activeteleop run map`: the fleet's map over Zenoh (a thin shell around MapNode).

Runs on the ground (protocol/access.py). Subscribes to every vehicle's
``activeteleop/v1/*/estimator/map`` (ZenohNode.subscribe with ANY_VEHICLE: each FeatureMap
decoded and checked as every subscription's, a malformed or future one counted under its key
in the service's ServiceStatus and dropped) and keeps the latest map of each vehicle
(node.py). At ``publish_hz`` it merges them (fusion.py, ``fusion``: "independent" or
"intersection") and publishes a FleetMap on ``activeteleop/v1/fleet/map/world`` (the vehicle id
keys.FLEET), stamped with the newest of the maps merged. ``vehicles``: the vehicle ids to merge
(empty: every vehicle whose map arrives). A vehicle whose map is older than ``stale_after_s``
(from its receipt) is still merged, with its last map, and flagged stale in the FleetMap and
the log: a killed estimator leaves the fleet's map intact. Nothing is published before the
first map arrives.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.map.fusion import FUSIONS
from activeteleop.services.map.node import FleetSnapshot, MapNode, valid_vehicle
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.settings import load_checked
from activeteleop.services.runtime.zenoh_node import ZenohNode

SERVICE = "map"
TOPIC = "world"
#: What the service reads: every vehicle's estimator map.
SOURCE = ("estimator", "map")
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapSettings:
    """fusion: "independent" (information fusion) or "intersection" (covariance intersection,
    for errors correlated between the vehicles); publish_hz: FleetMaps per second; vehicles:
    the vehicle ids to merge (empty: every vehicle seen); stale_after_s: a vehicle whose last
    map arrived longer ago is flagged stale (and still merged)."""

    fusion: str = "independent"
    publish_hz: float = 1.0
    vehicles: tuple[str, ...] = ()
    stale_after_s: float = 5.0


def check_settings(s: MapSettings) -> MapSettings:
    """s, or ValueError naming the first bad field (the types were checked on loading)."""
    if s.fusion not in FUSIONS:
        raise ValueError(f"{SERVICE}.fusion must be one of {', '.join(FUSIONS)}, got "
                         f"{s.fusion!r}")
    if not 0 < s.publish_hz <= 100:
        raise ValueError(f"{SERVICE}.publish_hz must be in (0, 100], got {s.publish_hz!r}")
    if not s.stale_after_s > 0:
        raise ValueError(f"{SERVICE}.stale_after_s must be > 0, got {s.stale_after_s!r}")
    for v in s.vehicles:
        if not valid_vehicle(v):
            raise ValueError(f"{SERVICE}.vehicles: {v!r} is not a vehicle id")
    if len(set(s.vehicles)) != len(s.vehicles):
        raise ValueError(f"{SERVICE}.vehicles: an id is listed twice in {list(s.vehicles)}")
    if len(s.vehicles) > codec.MAX_FLEET_VEHICLES:
        raise ValueError(f"{SERVICE}.vehicles: at most {codec.MAX_FLEET_VEHICLES}, got "
                         f"{len(s.vehicles)}")
    return s


def fleet_map_message(snapshot: FleetSnapshot, header: pb.Header) -> pb.FleetMap:
    return messages.fleet_map(header, snapshot.merged, snapshot.stamps_ns, snapshot.fusion,
                              snapshot.stale)


class MapShell:
    """The node behind a lock: fed by the subscriber's thread, merged by the main loop."""

    def __init__(self, node: MapNode, drops: codec.DropCounters) -> None:
        self.node = node
        self.lock = threading.Lock()
        self.drops = drops
        self._stale: tuple[str, ...] = ()

    def on_map(self, msg: pb.FeatureMap, vehicle: str) -> None:
        """A vehicle's decoded, valid map (ZenohNode's subscription of every vehicle)."""
        if not valid_vehicle(vehicle):     # it could never be named in a FleetMap
            self.drops.drop(f"{keys.PREFIX}/{keys.VERSION}/{vehicle}/{SOURCE[0]}/{SOURCE[1]}",
                            "invalid",
                            f"vehicle id {vehicle[:40]!r}")
            return
        arrays = messages.feature_map_arrays(msg)
        with self.lock:
            self.node.on_map(vehicle, msg.header.stamp_ns, arrays, zenoh_node.local_time_s())

    def snapshot(self) -> FleetSnapshot | None:
        with self.lock:
            held = dict(self.node.maps)
        snap = self.node.merged(zenoh_node.local_time_s(), held)
        if snap is not None and snap.stale_vehicles != self._stale:
            now_stale = set(snap.stale_vehicles) - set(self._stale)
            back = set(self._stale) - set(snap.stale_vehicles)
            if now_stale:
                _log.warning("no map from %s for more than %g s: its last map is still merged",
                             ", ".join(sorted(now_stale)), self.node.stale_after_s)
            if back:
                _log.info("maps from %s again", ", ".join(sorted(back)))
            self._stale = snap.stale_vehicles
        return snap


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_checked(config, SERVICE, MapSettings(), check_settings)
    node = MapNode(s.fusion, s.vehicles, s.stale_after_s)
    zn = ZenohNode(SERVICE, vehicle=keys.FLEET)
    zn.serve_settings(s)
    try:
        pub = zn.publisher(TOPIC)
        shell = MapShell(node, zn.drops)
        zn.subscribe(*SOURCE, shell.on_map, vehicle=zenoh_node.ANY_VEHICLE)
        zn.ready()
        _log.info("merging the maps of %s (%s fusion) into %s at %g Hz",
                  ", ".join(s.vehicles) or "every vehicle", s.fusion, pub.key, s.publish_hz)
        published = 0
        while not zn.stop.wait(1.0 / s.publish_hz):
            try:
                snap = shell.snapshot()
                if snap is not None and pub.put(fleet_map_message(snap,
                                                                  pub.header(snap.stamp_ns))):
                    published += 1
            except Exception:  # a merge gone wrong must not take the service down
                _log.exception("merging the maps failed")
        _log.info("stopping: %d fleet maps published (%d refused); vehicle maps: %d "
                  "accepted, %d out of order, %d malformed, %d of vehicles not merged, %d of "
                  "vehicles beyond %d; %d features left out (covariance not positive "
                  "definite)", published, pub.refused, node.accepted, node.out_of_order,
                  node.bad_maps, node.ignored, node.refused_vehicles,
                  codec.MAX_FLEET_VEHICLES, node.bad_features)
    finally:
        zn.close()
    return 0
