"""services.viz.scene: bus messages into Foxglove's schemas (geometry, channels, throttling)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from scipy.spatial.transform import Rotation
from support import embedded_message_class

from activeteleop.protocol import codec, frames, keys, messages
from activeteleop.services.uav_sim.camera import CameraConfig, true_bearings, visible
from activeteleop.services.viz import scene
from activeteleop.services.viz.scene import FoxgloveScene, FoxgloveScenes, SceneConfig

MS = 1_000_000
V = "uav1"


def decode_with_embedded_schema(m: scene.FoxgloveMessage):
    """Parse a payload with a class built from the channel's own FileDescriptorSet only."""
    return embedded_message_class(m.schema_name, m.schema_data).FromString(m.payload)


def _payload(msg) -> bytes:
    return codec.encode(msg)


def _feed(sc, service, topic, msg):
    return sc.on_payload(keys.key(V, service, topic), _payload(msg))


@pytest.fixture
def stamper():
    return codec.HeaderStamper("test")


def test_camera_frame_is_the_optical_frame_of_frames_py():
    rot = Rotation.from_quat(scene.CAMERA_IN_UAV)
    assert np.allclose(rot.apply([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0])    # image x: east
    assert np.allclose(rot.apply([0.0, 1.0, 0.0]), [0.0, -1.0, 0.0])   # image y: south
    assert np.allclose(rot.apply([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])   # optical axis: down
    assert np.allclose(rot.as_matrix(), frames.R_WORLD_FROM_CAMERA)


def test_footprint_corners_project_to_the_image_corners():
    cam = CameraConfig(width=320, height=240, hfov_deg=90.0)
    K, _ = cam.intrinsics()
    p = np.array([3.0, -2.0, 32.0])
    corners = scene.ground_footprint(p, K, cam.width, cam.height)
    assert np.allclose(corners[:, 2], 0.0)
    s = true_bearings(p, corners)
    uv = (K @ (s / s[:, 2:3]).T).T[:, :2]
    assert np.allclose(uv, [[0, 0], [320, 0], [320, 240], [0, 240]], atol=1e-9)
    inside = corners.mean(axis=0) + 0.9 * (corners - corners.mean(axis=0))
    outside = corners.mean(axis=0) + 1.1 * (corners - corners.mean(axis=0))
    assert visible(cam, true_bearings(p, inside)).all()
    assert not visible(cam, true_bearings(p, outside)).any()
    assert scene.ground_footprint(np.array([0.0, 0.0, -1.0]), K, 320, 240) is None


def test_ellipsoids_have_the_covariance_axes_and_sigmas():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(50, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) + 1e-3 * np.eye(3)
    quats, sizes = scene.covariance_ellipsoids(cov, n_sigma=2.0)
    rot = Rotation.from_quat(quats).as_matrix()
    sigma = sizes / (2 * 2.0)
    rebuilt = rot @ (sigma[:, :, None] ** 2 * np.eye(3)) @ np.swapaxes(rot, 1, 2)
    assert np.allclose(rebuilt, cov)
    _, clipped = scene.covariance_ellipsoids(np.zeros((1, 3, 3)), 2.0, min_size=0.05)
    assert np.all(clipped == 0.05)


def test_estimation_figures_against_a_hand_computed_map():
    truth = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [np.nan] * 3])
    p_uav = np.array([0.0, 0.0, 32.0])
    chi_true = 1.0 / np.linalg.norm(truth[:2] - p_uav, axis=1)
    fmap = messages.FeatureMapArrays(
        ids=np.array([0, 1, 2]), positions=np.array([[0.0, 0.0, 3.0], [10.0, 4.0, 0.0],
                                                     [5.0, 5.0, 5.0]]),
        covariances=np.tile(np.eye(3), (3, 1, 1)), tracked=np.array([True, False, True]),
        inverse_depth=np.array([chi_true[0] + 0.01, 0.5, 0.1]),
        inverse_depth_var=np.ones(3), reinitialisations_neighbours=2, reinitialisations_gps=1)
    out = scene.estimation_figures(fmap, truth, p_uav)
    assert out["features"] == 3 and out["tracked"] == 2
    assert out["chi_tot_per_m"] == pytest.approx(0.01)      # id 1 lost, id 2 has no truth
    assert out["map_rmse_m"] == pytest.approx(np.sqrt((9 + 16) / 2))
    assert scene.estimation_figures(fmap, None, p_uav)["chi_tot_per_m"] is None


def test_a_flight_becomes_transforms_scene_image_and_estimates(stamper):
    sc = FoxgloveScene(V)
    cam = CameraConfig(width=32, height=24)
    K, D = cam.intrinsics()
    truth = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 0.0]])
    out = _feed(sc, "uav-sim", "truth", messages.feature_truth(stamper.header(0), [0, 1], truth))
    out += _feed(sc, "uav-sim", "camera/calibration", messages.camera_calibration(
        stamper.header(0), cam.width, cam.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], D))
    for k in range(200):  # 1 s at 200 Hz
        t = 5 * MS * k
        out += _feed(sc, "uav-sim", "state", messages.uav_state(
            stamper.header(t), [0.01 * k, 0.0, 32.0], [2.0, 0.0, 0.0], 32.0, hovering=False))
    yy, xx = np.mgrid[0:24, 0:32]
    pixels = np.stack([8 * xx, 10 * yy, 255 - 8 * xx], axis=-1).astype(np.uint8)
    out += _feed(sc, "uav-sim", "camera/image", messages.camera_image(stamper.header(MS * 990),
                                                                      pixels, "rgb8"))
    out += _feed(sc, "estimator", "force", messages.assistive_force(
        stamper.header(MS * 995), [0.0, 0.5], [0.0, 1.0], 2))
    out += _feed(sc, "estimator", "map", messages.feature_map(
        stamper.header(MS * 995), [0, 1], truth + 0.1, np.tile(np.eye(3), (2, 1, 1)),
        [True, True], [0.03, 0.03], [1e-4, 1e-4], 0, 0))

    by_topic: dict[str, list] = {}
    for m in out:
        by_topic.setdefault(m.topic, []).append(m)
    assert set(by_topic) == {"/tf", "/uav1/scene", "/uav1/camera/image",
                             "/uav1/camera/calibration", "/uav1/estimation"}
    # every protobuf payload parses with nothing but its channel's embedded schema
    for m in out:
        if m.message_encoding == "protobuf":
            assert m.schema_encoding == "protobuf"
            decode_with_embedded_schema(m)
    # throttled in stamp time: tf at 50 Hz, the vehicle's entities at 10 Hz
    assert len(by_topic["/tf"]) == 50
    tf = FrameTransforms.FromString(by_topic["/tf"][-1].payload)
    assert [(t.parent_frame_id, t.child_frame_id) for t in tf.transforms] == [
        ("world", "uav1"), ("uav1", "uav1/camera")]
    assert tf.transforms[0].translation.x == pytest.approx(0.01 * 196)
    (image_msg,) = by_topic["/uav1/camera/image"]
    assert image_msg.schema_name == "foxglove.CompressedImage"
    image = CompressedImage.FromString(image_msg.payload)
    assert image.frame_id == "uav1/camera" and image.format == "jpeg"
    assert image.timestamp.nanos == 990 * MS
    bgr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(bgr[:, :, ::-1].astype(int) - pixels).mean() < 3.0   # RGB, JPEG at 90
    updates = [SceneUpdate.FromString(m.payload) for m in by_topic["/uav1/scene"]]
    entities = {e.id: e for u in updates for e in u.entities}
    assert {"uav1/body", "uav1/path", "uav1/footprint", "uav1/force", "uav1/map",
            "uav1/map/ids", "uav1/truth"} <= set(entities)
    assert sum(any(e.id == "uav1/body" for e in u.entities) for u in updates) == 10
    arrow = entities["uav1/force"].arrows[0]
    heading = Rotation.from_quat([arrow.pose.orientation.x, arrow.pose.orientation.y,
                                  arrow.pose.orientation.z, arrow.pose.orientation.w])
    assert np.allclose(heading.apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])   # F_a points north
    assert arrow.shaft_length + arrow.head_length == pytest.approx(0.5 * 4.0)
    assert len(entities["uav1/map"].spheres) == 2 and len(entities["uav1/truth"].cubes) == 2
    est = json.loads(by_topic["/uav1/estimation"][0].payload)
    assert est["tracked"] == 2 and est["map_rmse_m"] == pytest.approx(0.1 * np.sqrt(3))
    assert est["timestamp"] == {"sec": 0, "nsec": 995 * MS}
    schema = json.loads(by_topic["/uav1/estimation"][0].schema_data)
    assert set(est) <= set(schema["properties"])
    # plain JSON Schema types: Lichtblick could not decode ["number", "null"]
    types = [p.get("type") for p in schema["properties"].values()]
    assert all(isinstance(t, str) for t in types), types


def test_invalid_payloads_are_counted_other_vehicles_and_keys_ignored(stamper):
    scenes = FoxgloveScenes(SceneConfig())
    assert scenes.on_payload(keys.key(V, "uav-sim", "state"), b"\xff\x00garbage") == []
    assert scenes.drops() == 1
    msg = messages.uav_state(stamper.header(0), [0, 0, 32], [0, 0, 0], 32.0, hovering=True)
    assert {m.topic for m in scenes.on_payload(keys.key("uav2", "uav-sim", "state"),
                                               _payload(msg))} == {"/tf", "/uav2/scene"}
    assert scenes.on_payload("not/a/bus/key", _payload(msg)) == []
    assert scenes.on_payload(keys.key(V, "vision", "bearings"), b"") == []   # no scene of it
    assert set(scenes.scenes) == {"uav1", "uav2"}


@pytest.mark.parametrize("fmt, encoding", [("raw", "rgb8"), ("jpeg", "mono16")])
def test_raw_images_are_passed_through_exactly(stamper, fmt, encoding):
    """image_format raw, or an encoding JPEG cannot hold: the embedded RawImage, as is."""
    sc = FoxgloveScene(V, SceneConfig(image_format=fmt))
    dtype, channels = messages.IMAGE_LAYOUTS[encoding]
    pixels = np.random.default_rng(1).integers(0, 200, size=(6, 8, channels)).astype(dtype)
    (m,) = _feed(sc, "uav-sim", "camera/image",
                 messages.camera_image(stamper.header(7), pixels.squeeze(), encoding))
    assert m.schema_name == "foxglove.RawImage"
    image = RawImage.FromString(m.payload)
    assert image.frame_id == "uav1/camera" and image.encoding == encoding
    assert image.data == pixels.tobytes()


def test_a_bad_image_format_is_refused():
    with pytest.raises(ValueError, match="image_format"):
        SceneConfig(image_format="png")


def test_an_unknown_figure_is_left_out_of_the_estimation_message(stamper):
    """No truth yet: chi_tot and the map RMSE are unknown, so absent (not null)."""
    sc = FoxgloveScene(V)
    out = _feed(sc, "estimator", "map", messages.feature_map(
        stamper.header(MS * 995), [0, 1], np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)),
        [True, False], [0.03, 0.03], [1e-4, 1e-4], 0, 0))
    (est,) = [json.loads(m.payload) for m in out if m.topic == "/uav1/estimation"]
    assert "chi_tot_per_m" not in est and "map_rmse_m" not in est
    assert est["features"] == 2 and est["tracked"] == 1


def test_the_fleets_map_is_drawn_coloured_by_its_contributors(stamper):
    """A FleetMap on fleet/map/world: the fleet's scene draws every merged feature, coloured by
    how many vehicles hold it."""
    from activeteleop.services.map.fusion import VehicleMap, merge

    eye = np.tile(np.eye(3), (2, 1, 1)) * 0.04
    a = VehicleMap(np.array([1, 5]), np.array([[0.0, 0, 1], [5, 5, 2]]), eye)
    b = VehicleMap(np.array([5, 9]), np.array([[5.1, 5, 2], [9, 9, 3]]), eye)
    merged = merge({"uav1": a, "uav2": b})
    msg = messages.fleet_map(stamper.header(7), merged, [5, 7])
    out = FoxgloveScenes(SceneConfig()).on_payload(keys.key(keys.FLEET, "map", "world"),
                                                   _payload(msg))
    assert [m.topic for m in out] == ["/fleet/scene"]
    update = SceneUpdate()
    update.ParseFromString(out[0].payload)
    entity = {e.id: e for e in update.entities}["fleet/map"]
    assert len(entity.spheres) == 3
    one, two = (scene._color(*c) for c in scene.CONTRIBUTOR_COLORS[:2])
    assert [s.color for s in entity.spheres] == [one, two, one]
    assert entity.spheres[1].pose.position.x == pytest.approx(5.05)


def test_a_vehicle_whose_state_stopped_is_labelled_with_its_age_until_it_is_back():
    scene = FoxgloveScene("uav1")
    assert scene.staleness(10**18) == []                 # nothing seen: nothing to say
    stamper = codec.HeaderStamper("uav-sim")
    t = 1_700_000_000_000_000_000
    scene.on_message(messages.uav_state(stamper.header(t), [3.0, 4.0], [0.0, 0.0], 32.0,
                                        hovering=True))
    assert scene.staleness(t + 500_000_000) == []
    (label,) = scene.staleness(t + 12_000_000_000)
    update = SceneUpdate.FromString(label.payload)
    (entity,) = update.entities
    assert label.topic == "/uav1/scene" and entity.id == "uav1/stale"
    assert entity.texts[0].text.startswith("uav1: no state for 12 s")
    assert abs(entity.texts[0].pose.position.x - 3.0) < 1e-9
    scene.on_message(messages.uav_state(stamper.header(t + 13_000_000_000), [3.0, 4.0],
                                        [0.0, 0.0], 32.0, hovering=True))
    (gone,) = scene.staleness(t + 13_100_000_000)
    assert [d.id for d in SceneUpdate.FromString(gone.payload).deletions] == ["uav1/stale"]
    assert scene.staleness(t + 13_200_000_000) == []
