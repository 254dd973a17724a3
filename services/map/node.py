"""The map service's node, without I/O: the latest map of each vehicle, and their merge.

`on_map` keeps a vehicle's newest map (by its header stamp: one stamped earlier than the map
held arrived out of order and is ignored); `merged` fuses the maps held (fusion.py). A vehicle
whose last map arrived more than `stale_after_s` ago (the node's clock: the receipt times the
caller gives, monotonic seconds) is still merged, since its map is what it last knew of the
world and a stopped estimator must not take its features out of the fleet's map, but it is
flagged stale. A feature whose covariance is not positive definite (the codec lets a zero
variance through) or too badly conditioned to invert cannot be fused in information form: it
is left out of that vehicle's map and counted."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import codec, keys
from activeteleop.services.map.fusion import FUSIONS, Fusion, MergedMap, VehicleMap, merge

#: Smallest ratio of a covariance's eigenvalues (least / largest) that is fused.
MIN_CONDITION = 1e-12


@dataclass(frozen=True)
class Held:
    """A vehicle's map as held: the map, its header stamp (ns) and when it arrived (s)."""

    vmap: VehicleMap
    stamp_ns: int
    received_s: float


@dataclass(frozen=True)
class FleetSnapshot:
    """A merge: the merged map, and per vehicle (aligned with merged.vehicles) the stamp of
    the map merged and whether it is stale."""

    merged: MergedMap
    stamps_ns: tuple[int, ...]
    stale: tuple[bool, ...]
    fusion: Fusion

    @property
    def stamp_ns(self) -> int:
        """The newest of the maps' stamps (the FleetMap's header stamp)."""
        return max(self.stamps_ns)

    @property
    def stale_vehicles(self) -> tuple[str, ...]:
        return tuple(v for v, s in zip(self.merged.vehicles, self.stale, strict=True) if s)


class MapNode:
    """The fleet's map from the vehicles' latest maps (module doc).

    vehicles: the vehicles to merge (empty: every vehicle whose map arrives, up to
    codec.MAX_FLEET_VEHICLES; later ones are refused and counted)."""

    def __init__(self, fusion: Fusion = "independent", vehicles: Iterable[str] = (),
                 stale_after_s: float = 5.0) -> None:
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}, got {fusion!r}")
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s must be > 0, got {stale_after_s!r}")
        self.vehicles = tuple(vehicles)
        if len(self.vehicles) > codec.MAX_FLEET_VEHICLES:
            raise ValueError(f"at most {codec.MAX_FLEET_VEHICLES} vehicles, got "
                             f"{len(self.vehicles)}")
        for v in self.vehicles:
            if not valid_vehicle(v):
                raise ValueError(f"vehicle id {v!r} is not a valid vehicle id")
        self.fusion: Fusion = fusion
        self.stale_after_s = float(stale_after_s)
        self.maps: dict[str, Held] = {}
        self.accepted = 0
        self.bad_vehicle_ids = 0    # not a vehicle id of the key table (or keys.FLEET)
        self.ignored = 0            # a vehicle not in `vehicles`
        self.refused_vehicles = 0   # beyond MAX_FLEET_VEHICLES
        self.out_of_order = 0       # stamped earlier than the map held
        self.bad_features = 0       # covariance not positive definite
        self.bad_maps = 0           # shapes or ids a VehicleMap refuses

    def on_map(self, vehicle: str, stamp_ns: int, arrays, received_s: float) -> bool:
        """A vehicle's map (anything with ids (n,), positions (n, 3), covariances (n, 3, 3),
        such as messages.FeatureMapArrays), stamped stamp_ns, arrived at received_s; True if
        it is now the one held for the vehicle."""
        if not valid_vehicle(vehicle):
            self.bad_vehicle_ids += 1
            return False
        if self.vehicles and vehicle not in self.vehicles:
            self.ignored += 1
            return False
        held = self.maps.get(vehicle)
        if held is None and len(self.maps) >= codec.MAX_FLEET_VEHICLES:
            self.refused_vehicles += 1
            return False
        if held is not None and stamp_ns < held.stamp_ns:
            self.out_of_order += 1
            return False
        try:
            vmap = _usable(np.asarray(arrays.ids, dtype=np.int64),
                           np.asarray(arrays.positions, dtype=np.float64),
                           np.asarray(arrays.covariances, dtype=np.float64))
        except ValueError:
            self.bad_maps += 1
            return False
        self.bad_features += len(arrays.ids) - vmap.ids.size
        self.maps[vehicle] = Held(vmap, int(stamp_ns), float(received_s))
        self.accepted += 1
        return True

    def merged(self, now_s: float, maps: Mapping[str, Held] | None = None
               ) -> FleetSnapshot | None:
        """The merge at now_s (s, the clock of on_map's received_s) of the maps held, or of
        `maps` (a copy of `self.maps` taken under the caller's lock, so that on_map can go on
        during the merge); None while there is no map."""
        maps = self.maps if maps is None else maps
        if not maps:
            return None
        vehicles = sorted(maps)
        result = merge({v: maps[v].vmap for v in vehicles}, self.fusion)
        return FleetSnapshot(
            result, tuple(maps[v].stamp_ns for v in vehicles),
            tuple(now_s - maps[v].received_s > self.stale_after_s for v in vehicles),
            self.fusion)


def valid_vehicle(vehicle: str) -> bool:
    """Whether vehicle may be named in a FleetMap: a vehicle id of the key table, not the
    fleet's own (keys.FLEET)."""
    return (keys.is_name(vehicle) and len(vehicle) <= codec.MAX_SOURCE_LEN
            and vehicle != keys.FLEET)


def _usable(ids: np.ndarray, positions: np.ndarray, covariances: np.ndarray) -> VehicleMap:
    """The VehicleMap of the features whose values are finite and whose covariance is positive
    definite with its eigenvalues within 1/MIN_CONDITION of each other (its inverse, the
    information of the fusion, then exists in floating point); ValueError for inconsistent
    shapes or duplicate ids."""
    n = ids.shape[0]
    if positions.shape != (n, 3) or covariances.shape != (n, 3, 3):
        raise ValueError("inconsistent shapes")
    keep = np.isfinite(positions).all(axis=1) & np.isfinite(covariances).all(axis=(1, 2))
    if keep.any():
        c = covariances[keep]
        sym = 0.5 * (c + c.transpose(0, 2, 1))
        w = np.linalg.eigvalsh(sym)
        ok = (w[:, 0] > 0) & (w[:, 0] > MIN_CONDITION * w[:, -1])
        keep[np.flatnonzero(keep)[~ok]] = False
    return VehicleMap(ids[keep], positions[keep], covariances[keep])
