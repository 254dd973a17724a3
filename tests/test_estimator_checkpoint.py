"""The estimator's checkpoint (issue 25, faults lose nothing: services/estimator/checkpoint.py,
EstimatorNode.checkpoint/resume, FeatureMap.state/restore, NavigationFilter.resume): a
restarted estimator resumes with every feature, its world estimate and its neighbours; the
features in view are re-acquired by id at the next image; the navigation filter's position
variance grows with the time it was down; a torn or foreign file is refused."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.estimator import checkpoint, feature_map
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
from activeteleop.services.uav_sim import camera as cam
from activeteleop.services.uav_sim import world

RNG_SEED = 3


def _flown(seconds: float = 12.0) -> tuple[EstimatorNode, np.ndarray, np.ndarray, float]:
    """A node after a flight east over 25 features at 1 m/s: (node, features, camera, t)."""
    features = world.feature_cluster(np.random.default_rng(RNG_SEED), 25, 20.0)
    node = EstimatorNode(EstimatorConfig())
    config = cam.CameraConfig()
    rng = np.random.default_rng(RNG_SEED + 1)
    v = np.array([1.0, 0.0, 0.0])
    p = np.array([-8.0, 0.0, 32.0])
    t = 0.0
    for k in range(int(seconds * 15)):
        for j in range(13):                        # 200 Hz telemetry
            node.on_velocity(t + j * 0.005, v + rng.normal(0, 0.05, 3) * [1, 1, 0])
        node.on_command(t, v[:2])
        if k % 2 == 0:
            node.on_gps(t, p + rng.normal(0, 2.7, 3) * [1, 1, 0])
        t += 1 / 15
        p = p + v / 15
        s = cam.true_bearings(p, features)
        seen = cam.visible(config, s)
        node.on_frame(t, np.flatnonzero(seen), s[seen])
    return node, features, p, t


def test_a_resumed_estimator_has_every_feature_and_re_acquires_those_in_view(tmp_path):
    node, features, p, t = _flown()
    path = checkpoint.path_for(tmp_path, "uav1")
    checkpoint.write(path, node.checkpoint())
    ids, positions, covs = node.map.world_estimate()
    assert ids.size >= 10

    resumed = EstimatorNode(EstimatorConfig())
    resumed.resume(checkpoint.read(path))
    r_ids, r_positions, r_covs = resumed.map.world_estimate()
    np.testing.assert_array_equal(r_ids, ids)
    np.testing.assert_array_equal(r_positions, positions)
    np.testing.assert_array_equal(r_covs, covs)
    assert not resumed.map.tracked[:len(resumed.map)].any()      # lost until seen again
    assert resumed.map.reinit_counts == node.map.reinit_counts
    for fid in ids[:5]:
        np.testing.assert_array_equal(resumed.map.neighbours(fid), node.map.neighbours(fid))

    # 1.5 s later (the restart), 1.5 m further east: the next image re-acquires by id, the
    # features tracked at the checkpoint giving the camera's displacement from their bearings
    gap = 1.5
    p2 = p + np.array([gap, 0.0, 0.0])
    s = cam.true_bearings(p2, features)
    seen = cam.visible(cam.CameraConfig(), s)
    in_view = set(np.flatnonzero(seen).tolist())
    resumed.on_velocity(t + gap, np.array([1.0, 0.0, 0.0]))
    out = resumed.on_frame(t + gap, np.flatnonzero(seen), s[seen])
    T, cov_T, relocated = resumed.relocation
    tracked_then = set(ids[node.map.tracked[node.map.rows(ids)]].tolist())
    assert set(relocated.tolist()) == in_view & tracked_then and len(relocated) >= 5
    np.testing.assert_allclose(T, [-gap, 0.0, 0.0], atol=0.05)      # -R (1.5, 0, 0)
    assert np.sqrt(np.trace(cov_T)) < 0.1
    assert {r.feature_id for r in out.update.reinitialised} == (in_view & set(ids.tolist())
                                                                 - set(relocated.tolist()))
    assert out.update.new == sorted(in_view - set(ids.tolist()))
    # the map is as good as before the kill, and honest; the position moved with the camera
    a_ids, a_pos, a_cov = resumed.map.world_estimate()
    err = a_pos - features[a_ids]
    before = np.sqrt(np.mean(np.sum((positions - features[ids]) ** 2, axis=1)))
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 1.1 * before
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(a_cov), err)
    assert np.median(nees) < 3.0, np.median(nees)
    position, position_cov = resumed.camera_position()
    moved = position[:2] - node.camera_position()[0][:2]
    np.testing.assert_allclose(moved, [gap, 0.0], atol=0.05)
    assert position_cov[0, 0] < node.camera_position()[1][0, 0] + 0.05


def test_too_few_old_features_in_view_fall_back_to_the_re_initialisation():
    node, features, p, t = _flown()
    resumed = EstimatorNode(EstimatorConfig())
    resumed.resume(node.checkpoint())
    ids = node.map.ids[:len(node.map)][:2]
    s = cam.true_bearings(p, features[ids])
    resumed.on_velocity(t + 1.0, np.zeros(3))
    out = resumed.on_frame(t + 1.0, ids, s)
    assert resumed.relocation is None
    assert {r.method for r in out.update.reinitialised} == {"gps"}


def test_the_translation_from_bearings_is_exact_without_noise_and_refuses_one_ray():
    rng = np.random.default_rng(5)
    p_then = rng.uniform([-10, -10, 20], [10, 10, 35], (12, 3))
    T_true = np.array([0.7, -1.2, 0.3])
    b = (p_then + T_true) / np.linalg.norm(p_then + T_true, axis=1, keepdims=True)
    cov = np.repeat(np.eye(3)[None] * 1e-4, 12, axis=0)
    T, cov_T = feature_map.bearing_translation(p_then, cov, b, 3e-3)
    np.testing.assert_allclose(T, T_true, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(cov_T) > 0)
    with pytest.raises(ValueError, match="do not fix"):
        feature_map.bearing_translation(p_then[:1], cov[:1], b[:1], 3e-3)


def test_without_an_image_the_position_variance_grows_with_the_time_the_filter_was_down():
    node, _, p, t = _flown(4.0)
    before = node.camera_position()[1][0, 0]
    resumed = EstimatorNode(EstimatorConfig())
    resumed.resume(node.checkpoint())
    resumed.on_velocity(t + 2.0, np.zeros(3))
    after = resumed.camera_position()[1][0, 0]
    assert after - before == pytest.approx((3.0 * 2.0) ** 2, rel=0.01)
    np.testing.assert_allclose(resumed.camera_position()[0][:2],
                               node.camera_position()[0][:2], atol=0.5)


def test_a_checkpoint_is_replaced_whole_and_a_torn_or_foreign_one_is_refused(tmp_path):
    node, _, _, _ = _flown(3.0)
    path = checkpoint.path_for(tmp_path, "uav1")
    checkpoint.write(path, node.checkpoint())
    checkpoint.write(path, node.checkpoint())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["estimator-uav1.npz"]
    assert checkpoint.read(tmp_path / "none.npz") is None
    torn = tmp_path / "torn.npz"
    torn.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        checkpoint.read(torn)
    state = node.checkpoint()
    fresh = EstimatorNode(EstimatorConfig())
    with pytest.raises(ValueError, match="format"):
        fresh.resume({**state, "format": np.array(99)})
    with pytest.raises(ValueError, match="shape"):
        fresh.resume({**state, "map.x": state["map.x"][:-1]})
    with pytest.raises(ValueError, match="3-vector"):
        fresh.resume({**state, "nav.position": np.array([np.nan, 0.0, 0.0])})
    assert len(fresh.map) == 0                  # nothing of a refused checkpoint was kept


def test_the_checkpointer_writes_the_newest_state_off_the_callers_thread(tmp_path):
    node, _, _, _ = _flown(2.0)
    writer = checkpoint.Checkpointer(checkpoint.path_for(tmp_path, "uav1"))
    for _ in range(20):
        writer.offer(node.checkpoint())
    writer.close()
    assert 1 <= writer.written <= 20 and writer.failures == 0
    assert checkpoint.read(writer.path)["map.ids"].size == len(node.map)
