"""The estimator's checkpoint (issue 25, faults lose nothing: services/estimator/checkpoint.py,
EstimatorNode.checkpoint/resume, FeatureMap.state/restore, NavigationFilter.resume): a
restarted estimator resumes with every feature, its world estimate and its neighbours; the
features in view are re-acquired by id at the next image; the navigation filter's position
variance grows with the time it was down; a torn or foreign file is refused."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.estimator import checkpoint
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

    # 1.5 s later (the restart), 1.5 m further east: the next image re-acquires by id
    gap = 1.5
    p2 = p + np.array([gap, 0.0, 0.0])
    s = cam.true_bearings(p2, features)
    seen = cam.visible(cam.CameraConfig(), s)
    resumed.on_velocity(t + gap, np.array([1.0, 0.0, 0.0]))
    resumed.on_gps(t + gap, p2)
    out = resumed.on_frame(t + gap, np.flatnonzero(seen), s[seen])
    again = {r.feature_id for r in out.update.reinitialised}
    assert again == set(np.flatnonzero(seen)) & set(ids.tolist()) and out.update.new == [
        int(i) for i in np.flatnonzero(seen) if i not in set(ids.tolist())]
    assert len(resumed.map) == len(set(ids.tolist()) | set(np.flatnonzero(seen).tolist()))
    # the re-acquired features are where they were, within their covariance
    a_ids, a_pos, a_cov = resumed.map.world_estimate()
    truth = features[a_ids]
    err = a_pos - truth
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(a_cov), err)
    assert np.median(nees) < 3 * 3.0, np.median(nees)


def test_the_position_variance_grows_with_the_time_the_filter_was_down():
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
