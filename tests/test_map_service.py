"""The fleet's map service (issue 16): its node without Zenoh (the latest map of each vehicle,
the vehicles filter, a stale vehicle kept), the FleetMap message (builder, reader, validation),
its settings, and a real `activeteleop run map` process on loopback merging two vehicles' maps
and surviving garbage."""

from __future__ import annotations

import contextlib
import math
import re
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from service_process import Inbox, running_service, stop_and_undeclare

from activeteleop import cli
from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.codec import Decoder, HeaderStamper, encode, validate
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.map import fusion, service
from activeteleop.services.map.node import MapNode
from activeteleop.services.map.service import MapSettings, check_settings
from activeteleop.services.runtime.settings import SettingsError, load_checked

ROOT = Path(__file__).resolve().parents[1]
FLEET_KEY = "activeteleop/v1/fleet/map/world"


def vmap(ids, positions=None, covariances=None):
    """A vehicle's map as the reader gives it: ids (n,), positions (n, 3), covariances."""
    ids = np.asarray(ids, dtype=np.int64)
    n = ids.size
    positions = np.zeros((n, 3)) if positions is None else np.asarray(positions, float)
    covariances = np.tile(np.eye(3), (n, 1, 1)) if covariances is None else \
        np.asarray(covariances, float)
    return SimpleNamespace(ids=ids, positions=positions, covariances=covariances)


COV_A = np.diag([0.4, 0.4, 1.0])
COV_B = np.array([[1.0, 0.1, 0.0], [0.1, 0.3, 0.0], [0.0, 0.0, 0.5]])


def two_maps():
    """uav1 holds features 1, 2, 5; uav2 holds 5, 7; feature 5 is seen by both."""
    a = vmap([1, 2, 5], [[0, 0, 0], [1, 0, 0], [5.0, 5.0, 0.1]],
             [np.eye(3), np.eye(3), COV_A])
    b = vmap([5, 7], [[5.2, 4.9, -0.1], [7, 7, 0]], [COV_B, 2 * np.eye(3)])
    return a, b


def smaller_than(fused: np.ndarray, inputs) -> bool:
    """fused <= every input in the Loewner order, and of a smaller trace."""
    return all(np.linalg.eigvalsh(c - fused).min() >= -1e-12
               and np.trace(fused) < np.trace(c) for c in inputs)


# ---- the node ------------------------------------------------------------------------------

def test_two_vehicles_merge_into_the_union_with_their_contributors():
    node = MapNode()
    a, b = two_maps()
    assert node.merged(0.0) is None
    assert node.on_map("uav2", 2_000, b, 0.1) and node.on_map("uav1", 1_000, a, 0.2)
    snap = node.merged(0.5)
    m = snap.merged
    assert m.vehicles == ("uav1", "uav2") and snap.stamps_ns == (1_000, 2_000)
    assert snap.stamp_ns == 2_000 and snap.stale == (False, False)
    assert m.ids.tolist() == [1, 2, 5, 7]
    assert m.contributors.tolist() == [[True, False], [True, False], [True, True],
                                       [False, True]]
    assert m.contributors_of(5) == ("uav1", "uav2")
    # a feature of one map only is that map's estimate unchanged; the shared one is fused
    np.testing.assert_allclose(m.positions[3], [7, 7, 0], rtol=1e-12, atol=1e-12)
    assert smaller_than(m.covariances[2], (COV_A, COV_B))
    np.testing.assert_array_equal(m.covariances, m.covariances.transpose(0, 2, 1))
    direct = fusion.merge({"uav1": fusion.VehicleMap(a.ids, a.positions, a.covariances),
                           "uav2": fusion.VehicleMap(b.ids, b.positions, b.covariances)})
    np.testing.assert_allclose(m.positions, direct.positions)


def test_the_latest_map_of_a_vehicle_wins_and_an_older_one_is_ignored():
    node = MapNode()
    a, b = two_maps()
    node.on_map("uav1", 1_000, a, 0.0)
    node.on_map("uav2", 1_000, b, 0.0)
    newer = vmap([1, 9], [[0.5, 0, 0], [9, 9, 0]])
    assert node.on_map("uav1", 3_000, newer, 1.0)
    m = node.merged(1.0).merged
    assert m.ids.tolist() == [1, 5, 7, 9]        # re-made from the latest maps: 2 is gone
    np.testing.assert_allclose(m.positions[0], [0.5, 0, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(m.covariances[1], COV_B, rtol=1e-12, atol=1e-12)  # 5: uav2 alone
    assert not node.on_map("uav1", 2_000, a, 1.5)             # out of order
    assert node.out_of_order == 1 and node.merged(1.5).stamps_ns == (3_000, 1_000)
    assert node.merged(1.5).merged.ids.tolist() == [1, 5, 7, 9]


def test_the_vehicles_filter_merges_only_the_listed_vehicles():
    node = MapNode(vehicles=("uav1", "uav3"))
    a, b = two_maps()
    assert node.on_map("uav1", 1, a, 0.0)
    assert not node.on_map("uav2", 1, b, 0.0)
    assert node.ignored == 1
    snap = node.merged(0.0)
    assert snap.merged.vehicles == ("uav1",) and snap.merged.ids.tolist() == [1, 2, 5]
    every = MapNode()
    for bad in ("UAV3", keys.FLEET, "x" * 129):     # could never be named in a FleetMap
        assert not every.on_map(bad, 1, a, 0.0)
    assert every.bad_vehicle_ids == 3 and every.merged(0.0) is None


def test_a_stale_vehicle_is_still_merged_and_flagged():
    node = MapNode(stale_after_s=5.0)
    a, b = two_maps()
    node.on_map("uav1", 1_000, a, 0.0)          # its estimator then stops
    node.on_map("uav2", 1_000, b, 9.0)
    snap = node.merged(10.0)
    assert snap.merged.vehicles == ("uav1", "uav2") and snap.stale == (True, False)
    assert snap.stale_vehicles == ("uav1",)
    assert snap.merged.ids.tolist() == [1, 2, 5, 7]          # its features stay in the map
    assert smaller_than(snap.merged.covariances[2], (COV_A, COV_B))
    node.on_map("uav1", 2_000, a, 11.0)
    assert node.merged(11.0).stale == (False, False)


def test_features_that_cannot_be_fused_are_left_out_and_counted():
    node = MapNode()
    covs = [np.eye(3), np.zeros((3, 3)), np.diag([1.0, 1.0, 1e-20])]
    assert node.on_map("uav1", 1, vmap([1, 2, 3], covariances=covs), 0.0)
    assert node.bad_features == 2
    assert node.merged(0.0).merged.ids.tolist() == [1]
    assert not node.on_map("uav2", 1, vmap([4, 4]), 0.0)      # duplicate ids
    assert node.bad_maps == 1


def test_at_most_32_vehicles_and_a_known_fusion():
    node = MapNode(fusion="intersection")
    for i in range(codec.MAX_FLEET_VEHICLES):
        assert node.on_map(f"uav{i}", 1, vmap([i]), 0.0)
    assert not node.on_map("uav99", 1, vmap([99]), 0.0) and node.refused_vehicles == 1
    assert node.on_map("uav0", 2, vmap([0, 1]), 0.0)          # one already held: updated
    snap = node.merged(0.0)
    assert len(snap.merged.vehicles) == 32 and snap.fusion == "intersection"
    assert validate(service.fleet_map_message(snap, HeaderStamper("map").header(2))) is None
    with pytest.raises(ValueError, match="fusion must be one of"):
        MapNode(fusion="average")
    with pytest.raises(ValueError, match="not a valid vehicle id"):
        MapNode(vehicles=("UAV1",))


# ---- the message ---------------------------------------------------------------------------

def fleet_message() -> pb.FleetMap:
    node = MapNode()
    a, b = two_maps()
    node.on_map("uav1", 1_000, a, 0.0)
    node.on_map("uav2", 2_000, b, 0.0)
    node.on_map("uav3", 500, vmap([9]), -10.0)
    snap = node.merged(0.0)
    return service.fleet_map_message(snap, HeaderStamper("map").header(snap.stamp_ns))


def test_the_fleet_map_round_trips_through_the_codec():
    msg = fleet_message()
    assert validate(msg) is None
    assert list(msg.contributors) == [1, 1, 3, 2, 4]   # bit j: vehicles[j] holds the feature
    assert msg.header.stamp_ns == 2_000 and msg.fusion == pb.MAP_FUSION_INDEPENDENT
    out = Decoder(pb.FleetMap)(encode(msg), key=FLEET_KEY)
    assert out == msg
    arrays = messages.fleet_map_arrays(out)
    assert arrays.ids.tolist() == [1, 2, 5, 7, 9]
    assert arrays.vehicles == ("uav1", "uav2", "uav3") and arrays.fusion == "independent"
    assert arrays.stamps_ns.tolist() == [1_000, 2_000, 500]
    assert arrays.stale.tolist() == [False, False, True]
    assert arrays.contributors_of(5) == ("uav1", "uav2")
    assert arrays.contributors_of(9) == ("uav3",)
    assert arrays.contributors.shape == (5, 3) and arrays.covariances.shape == (5, 3, 3)
    assert smaller_than(arrays.covariances[2], (COV_A, COV_B))
    with pytest.raises(KeyError):
        arrays.contributors_of(4)
    assert codec.message_type_for_key(FLEET_KEY) is pb.FleetMap
    high = messages.contributor_masks(np.ones((1, 32), dtype=bool))
    assert high.tolist() == [2**32 - 1]


def _set(name, value):
    def apply(m):
        getattr(m, name)[0] = value
    return apply


def _append(name, value):
    return lambda m: getattr(m, name).append(value)


BAD_FLEET_MAPS = {
    "mask 0": (_set("contributors", 0), "a contributors mask is 0"),
    "mask of a 4th vehicle": (_set("contributors", 8), "names no vehicle of the 3"),
    "contributors short": (lambda m: m.contributors.pop(), "contributors has 4 values"),
    "vehicles unsorted": (_set("vehicles", "uav9"), "vehicles not sorted and unique"),
    "vehicle twice": (_set("vehicles", "uav2"), "vehicles not sorted and unique"),
    "bad vehicle id": (_set("vehicles", "UAV1"), "bad vehicle id 'UAV1'"),
    "vehicle id with a slash": (_set("vehicles", "a/b"), "bad vehicle id"),
    "33 vehicles": (lambda m: (m.ClearField("vehicles"),
                               m.vehicles.extend(f"v{i:02d}" for i in range(33))),
                    "33 vehicles, at most 32"),
    "stamps short": (lambda m: m.vehicle_map_stamps_ns.pop(), "vehicle_map_stamps_ns has 2"),
    "negative stamp": (_set("vehicle_map_stamps_ns", -1), "negative vehicle_map_stamps_ns"),
    "stale flags long": (_append("vehicle_stale", True), "vehicle_stale has 4"),
    "no fusion": (lambda m: setattr(m, "fusion", 0), "unspecified or unknown fusion"),
    "unknown fusion": (lambda m: setattr(m, "fusion", 7), "unspecified or unknown fusion"),
    "positions short": (lambda m: m.positions_m.pop(), "positions_m has 14 values"),
    "non-finite position": (_set("positions_m", math.nan), "non-finite positions_m"),
    "infinite covariance": (_set("covariances_m2", math.inf), "non-finite covariances_m2"),
    "asymmetric covariance": (lambda m: m.covariances_m2.__setitem__(1, 0.5),
                              "asymmetric covariances_m2"),
    "negative variance": (_set("covariances_m2", -1.0), "negative variance"),
    "ids unsorted": (lambda m: m.feature_ids.__setitem__(0, 8), "feature ids not sorted"),
    "duplicate ids": (lambda m: m.feature_ids.__setitem__(1, 1), "duplicate feature ids"),
    "id too large": (lambda m: m.feature_ids.__setitem__(4, 70000), "feature id above 65535"),
    "no header": (lambda m: m.ClearField("header"), "missing header"),
}


@pytest.mark.parametrize("case", sorted(BAD_FLEET_MAPS))
def test_codec_refuses_a_bad_fleet_map(case):
    mutate, reason = BAD_FLEET_MAPS[case]
    msg = fleet_message()
    mutate(msg)
    assert reason in (validate(msg) or ""), validate(msg)
    with pytest.raises(codec.InvalidMessageError):
        encode(msg)
    decoder = Decoder(pb.FleetMap)
    assert decoder(encode(msg, check=False), key=FLEET_KEY) is None
    assert decoder.drops.count(FLEET_KEY) == 1


def test_an_empty_fleet_map_is_valid_but_features_need_a_vehicle():
    h = HeaderStamper("map").header(0)
    empty = SimpleNamespace(ids=[], positions=np.zeros((0, 3)), covariances=np.zeros((0, 3, 3)),
                            vehicles=[], contributors=np.zeros((0, 0), bool))
    assert validate(messages.fleet_map(h, empty, [], "intersection")) is None
    orphan = messages.fleet_map(h, empty, [], "intersection")
    orphan.feature_ids.append(1)
    orphan.positions_m.extend([0, 0, 0])
    orphan.covariances_m2.extend(np.eye(3).ravel())
    orphan.contributors.append(1)
    assert "names no vehicle of the 0" in validate(orphan)


# ---- settings ------------------------------------------------------------------------------

@pytest.mark.parametrize("text,field", [
    ('fusion = "average"', "map.fusion must be one of independent, intersection"),
    ("publish_hz = 0", "map.publish_hz"),
    ("stale_after_s = -1", "map.stale_after_s"),
    ('vehicles = ["uav1", "UAV2"]', "map.vehicles: 'UAV2'"),
    ('vehicles = ["uav1", "uav1"]', "map.vehicles: an id is listed twice"),
    ('vehicles = ["fleet"]', "map.vehicles: 'fleet'"),
])
def test_a_bad_setting_names_its_field(tmp_path, text, field):
    path = tmp_path / "map.toml"
    path.write_text(f"[map]\n{text}\n")
    with pytest.raises(SettingsError, match=f"^{re.escape(str(path))}: .*{re.escape(field)}"):
        load_checked(path, service.SERVICE, MapSettings(), check_settings)


def test_settings_load_and_a_bad_file_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "map.toml"
    path.write_text('[map]\nfusion = "intersection"\npublish_hz = 2\nvehicles = ["uav1", '
                    '"uav2"]\nstale_after_s = 3.5\n')
    s = load_checked(path, service.SERVICE, MapSettings(), check_settings)
    assert s == MapSettings("intersection", 2.0, ("uav1", "uav2"), 3.5)
    path.write_text('[map]\nfusion = "mean"\n')
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "map", "--config", str(path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "map.fusion must be one of" in err and len(err.splitlines()) == 1
    assert cli.SERVICES["map"] == "activeteleop.services.map.service"


def test_the_shell_takes_each_vehicles_map_and_counts_an_id_no_fleet_map_can_name():
    """The decoding and the checks of every message are ZenohNode's (its subscription of every
    vehicle, tests/test_zenoh_node.py); the shell refuses what no FleetMap could name."""
    drops = codec.DropCounters()
    shell = service.MapShell(MapNode(), drops)
    a, b = two_maps()
    now = time.time_ns()

    def decoded(m) -> pb.FeatureMap:
        return Decoder(pb.FeatureMap)(feature_map_payload(HeaderStamper("e"), m, now))

    shell.on_map(decoded(a), "uav1")
    shell.on_map(decoded(b), "uav2")
    shell.on_map(decoded(b), "UAV4")
    shell.on_map(decoded(b), keys.FLEET)
    assert drops.by_key() == {f"activeteleop/v1/{v}/estimator/map": 1
                              for v in ("UAV4", keys.FLEET)}
    assert set(drops.by_kind()) == {"invalid"}
    snap = shell.snapshot()
    assert snap.merged.vehicles == ("uav1", "uav2") and snap.stamp_ns == now
    assert validate(service.fleet_map_message(snap, HeaderStamper("map").header(now))) is None


# ---- a real process on loopback -------------------------------------------------------------

@contextlib.contextmanager
def running_map(tmp_path: Path):
    with running_service(tmp_path, "map", "[map]\npublish_hz = 5.0\nstale_after_s = 30.0\n"
                         ) as running:
        yield running


def feature_map_payload(stamper: HeaderStamper, m, stamp_ns: int | None = None) -> bytes:
    n = m.ids.size
    stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
    msg = messages.feature_map(stamper.header(stamp_ns), m.ids, m.positions,
                               m.covariances, np.ones(n, bool), np.full(n, 0.03),
                               np.full(n, 1e-4), 0, 0)
    return encode(msg)


@pytest.mark.slow   # a process of its own: not for mutation testing
def test_the_service_merges_two_vehicles_and_survives_garbage(tmp_path):
    t_start = time.monotonic()
    with running_map(tmp_path) as (proc, session, stderr):
        fleet, status = Inbox(pb.FleetMap), Inbox(pb.ServiceStatus)
        subs = [session.declare_subscriber(FLEET_KEY, fleet),
                session.declare_subscriber(keys.key(keys.FLEET, "map", keys.STATUS_TOPIC),
                                           status)]
        encoding = zenoh.Encoding(codec.encoding(pb.FeatureMap))
        pubs = {v: session.declare_publisher(keys.key(v, "estimator", "map"))
                for v in ("uav1", "uav2")}
        stampers = {v: HeaderStamper("estimator") for v in pubs}
        maps = dict(zip(("uav1", "uav2"), two_maps(), strict=True))

        def publish_maps() -> None:
            for v, pub in pubs.items():
                pub.put(feature_map_payload(stampers[v], maps[v]), encoding=encoding)

        def both(msg) -> bool:
            return list(msg.vehicles) == ["uav1", "uav2"]

        try:
            msg = fleet.wait_for(both, 12.0, every=publish_maps)
            assert msg is not None, (f"no fleet map of both vehicles; rc {proc.poll()}, "
                                     f"{stderr.read_text()[-2000:]}")
            arrays = messages.fleet_map_arrays(msg)
            assert arrays.ids.tolist() == [1, 2, 5, 7]
            assert [arrays.contributors_of(i) for i in (1, 2, 5, 7)] == [
                ("uav1",), ("uav1",), ("uav1", "uav2"), ("uav2",)]
            assert list(msg.contributors) == [1, 1, 3, 2] and arrays.fusion == "independent"
            assert smaller_than(arrays.covariances[2], (COV_A, COV_B))
            assert msg.header.stamp_ns == max(msg.vehicle_map_stamps_ns) > 0
            assert not arrays.stale.any()

            # garbage on a vehicle's map key: counted and dropped, the service goes on
            rng = np.random.default_rng(16)
            good = feature_map_payload(stampers["uav1"], maps["uav1"])
            for _ in range(20):
                pubs["uav1"].put(rng.bytes(int(rng.integers(1, 200))), encoding=encoding)
                pubs["uav1"].put(good[: int(rng.integers(1, len(good)))], encoding=encoding)
                pubs["uav1"].put(b"")
            t_garbage = time.monotonic()
            uav1_key = keys.key("uav1", "estimator", "map")
            report = status.wait_for(lambda m: m.drops_by_key.get(uav1_key, 0) > 0, 4.0,
                                     t_garbage)
            assert report is not None, f"no drops reported: {stderr.read_text()[-2000:]}"
            later = fleet.wait_for(both, 3.0, time.monotonic())
            assert later is not None, "the service stopped publishing after the garbage"
            assert messages.fleet_map_arrays(later).ids.tolist() == [1, 2, 5, 7]
            assert proc.poll() is None
        finally:
            stop_and_undeclare(proc, stderr, *subs, *pubs.values())
    print(f"the map service test took {time.monotonic() - t_start:.1f} s; its log:\n"
          f"{stderr.read_text()[-1500:]}")
