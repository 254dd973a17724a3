"""The feature list L (Sec. V, Alg. 2): status, neighbours, re-initialisation (16) and GPS."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.protocol import frames
from activeteleop.services.estimator import dynamics, ekf
from activeteleop.services.estimator.feature_map import (
    FeatureMap,
    MapConfig,
    cartesian_estimate,
    initial_inverse_depth,
    neighbour_translation,
    reference_chi_variance,
    state_estimate,
)
from activeteleop.services.uav_sim import camera as cam

NOISE = ekf.EKFNoise.paper(3e-3)
V_COV = np.eye(3) * 0.5 / 33
GPS_COV = np.eye(3) * 7.5


def camera_frame_points(position: np.ndarray, features_w: np.ndarray) -> np.ndarray:
    return frames.world_to_camera(features_w - position)


def feed(fmap: FeatureMap, ids, position, features_w, v_world=None, dt=1 / 30,
         gps=None, gps_cov=GPS_COV):
    ids = np.asarray(ids, dtype=np.int64)
    v_world = np.zeros(3) if v_world is None else v_world
    s = cam.true_bearings(position, features_w[ids])
    return fmap.update(ids, s, frames.world_to_camera(v_world), np.zeros(3), dt, V_COV,
                       position if gps is None else gps, gps_cov)


def set_exact(fmap: FeatureMap, ids, position, features_w, std=1e-6):
    """Overwrite the camera-frame estimates of `ids` with the truth and a tiny covariance."""
    p = camera_frame_points(position, features_w[ids])
    x, P = state_estimate(p, np.repeat(np.eye(3)[None] * std**2, len(ids), axis=0))
    for k, fid in enumerate(ids):
        i = fmap.index_of(fid)
        fmap.x[i], fmap.P[i] = x[k], P[k]


def test_neighbour_translation_recovers_the_camera_displacement_from_exact_points():
    rng = np.random.default_rng(0)
    points_w = np.column_stack([rng.uniform(-20, 20, (6, 2)), rng.uniform(0, 15, 6)])
    old, new = np.array([0.0, 0.0, 32.0]), np.array([7.0, -3.0, 32.0])
    p_then = camera_frame_points(old, points_w)
    p_now = camera_frame_points(new, points_w)
    cov = np.repeat(np.eye(3)[None] * 0.01, 6, axis=0)
    T, cov_T = neighbour_translation(p_now, cov, p_then, cov)
    np.testing.assert_allclose(T, frames.world_to_camera(old - new), atol=1e-12)
    np.testing.assert_allclose(cov_T, np.eye(3) * 2 * 0.01 / 6, atol=1e-15)


def test_initial_inverse_depth_brackets_the_height_range():
    bearings = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    chi0, std = initial_inverse_depth(MapConfig(), bearings)
    for b, c, s in zip(bearings, chi0, std, strict=True):
        chi_ground = b[2] / 32.0
        chi_top = b[2] / (32.0 - 15.5)
        assert chi_ground < c < chi_top
        assert c - 2 * s < chi_ground and chi_top < c + 2 * s


def test_initial_inverse_depth_is_the_mean_height_and_half_the_height_range():
    """Alg. 2 line 9: chi_0 puts the point at the mean feature height on the measured ray; its
    standard deviation is half the spread of chi between the top of the height range and the
    ground: 0.5 (s_z / (h - h_max) - s_z / h)."""
    config = MapConfig(altitude=32.0, mean_feature_height=7.75, max_feature_height=15.5)
    bearings = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    chi0, std = initial_inverse_depth(config, bearings)
    np.testing.assert_allclose(chi0, [1 / 24.25, 0.8 / 24.25], rtol=1e-12)
    np.testing.assert_allclose(std, [0.5 * (1 / 16.5 - 1 / 32), 0.4 * (1 / 16.5 - 1 / 32)],
                               rtol=1e-12)
    assert reference_chi_variance(config) == pytest.approx((0.5 * (1 / 16.5 - 1 / 32)) ** 2,
                                                           rel=1e-12)


def test_initial_inverse_depth_of_a_grazing_ray_and_of_a_low_flight_stays_finite():
    """A bearing at the horizon counts as 1e-3 downward; a flight below the tallest feature
    height counts as 1 mm above it."""
    chi0, std = initial_inverse_depth(MapConfig(), np.array([[1.0, 0.0, 0.0]]))
    assert chi0[0] == pytest.approx(1e-3 / (32.0 - 7.75))
    low = MapConfig(altitude=10.0, mean_feature_height=5.0, max_feature_height=15.5)
    _, std = initial_inverse_depth(low, np.array([[0.0, 0.0, 1.0]]))
    assert std[0] == pytest.approx(0.5 * (1 / 1e-3 - 1 / 10.0))


def test_membership_rows_and_ids_are_integers():
    """Ids are marker ids (integers >= 0) kept in order of arrival; the first one has row 0."""
    rng = np.random.default_rng(9)
    features = np.column_stack([rng.uniform(-10, 10, (80, 2)), rng.uniform(0, 15, 80)])
    fmap = FeatureMap(MapConfig(), NOISE, capacity=2)
    pos = np.array([0.0, 0.0, 32.0])
    report = feed(fmap, [7, 0, 3], pos, features)
    assert 7 in fmap and 0 in fmap and 3 in fmap and 1 not in fmap and 500 not in fmap
    assert fmap.rows(np.array([7, 0, 3, 1, 500])).tolist() == [0, 1, 2, -1, -1]
    assert report.new == [7, 0, 3] and all(type(i) is int for i in report.new)
    report = feed(fmap, [79, 0], pos, features)           # a larger id grows the lookup
    assert fmap.index_of(79) == 3 and report.lost == [7, 3]
    assert all(type(i) is int for i in report.lost)
    ids, _, _ = fmap.world_estimate()
    assert ids.dtype.kind == "i" and ids.tolist() == [7, 0, 3, 79]
    with pytest.raises(KeyError) as missing:
        fmap.index_of(1)
    assert missing.value.args == (1,)
    with pytest.raises(KeyError) as missing:
        fmap.camera_estimate([7, 1, 0, 2])                 # 7 is row 0: it is there
    assert missing.value.args == ([1, 2],)
    with pytest.raises(ValueError, match="^feature ids must be integers >= 0$"):
        fmap.rows(np.array([-1]))


def test_status_follows_the_image_and_neighbours_are_the_shared_image():
    fmap = FeatureMap(MapConfig(), NOISE)
    features = np.array([[0, 0, 5.0], [5, 0, 3.0], [0, 5, 1.0], [-5, 0, 7.0]])
    pos = np.array([0.0, 0.0, 32.0])
    report = feed(fmap, [0, 1, 2, 3], pos, features)
    assert sorted(report.new) == [0, 1, 2, 3]
    assert all(fmap.status(f) == "tracked" for f in range(4))
    assert sorted(fmap.neighbours(0).tolist()) == [1, 2, 3]
    report = feed(fmap, [1, 2, 3], pos, features)
    assert report.lost == [0]
    assert fmap.status(0) == "lost"
    assert sorted(fmap.neighbours(1).tolist()) == [2, 3]
    # the lost feature keeps the neighbours of the last image in which it was tracked
    assert sorted(fmap.neighbours(0).tolist()) == [1, 2, 3]
    feed(fmap, [2, 3], pos, features)
    assert sorted(fmap.neighbours(0).tolist()) == [1, 2, 3]     # still, two images later
    assert sorted(fmap.neighbours(1).tolist()) == [2, 3]
    assert sorted(fmap.neighbours(2).tolist()) == [3]


def test_reentry_with_enough_neighbours_uses_16_and_lands_on_the_truth():
    rng = np.random.default_rng(1)
    features = np.column_stack([rng.uniform(-10, 10, (5, 2)), rng.uniform(0, 15, 5)])
    fmap = FeatureMap(MapConfig(min_neighbours=3), NOISE)
    p0 = np.array([0.0, 0.0, 32.0])
    feed(fmap, range(5), p0, features)
    set_exact(fmap, range(5), p0, features)
    feed(fmap, range(5), p0, features, dt=1e-9)  # snapshot now holds the exact estimates
    p1 = p0 + np.array([6.0, 4.0, 0.0])
    feed(fmap, [1, 2, 3, 4], p1, features, dt=1e-9)
    set_exact(fmap, [1, 2, 3, 4], p1, features)
    assert fmap.status(0) == "lost"
    report = feed(fmap, range(5), p1, features, dt=1e-9)
    (event,) = report.reinitialised
    assert event.feature_id == 0 and event.method == "neighbours" and event.neighbours_used == 4
    x, _ = fmap.camera_estimate([0])
    truth = camera_frame_points(p1, features[[0]])
    np.testing.assert_allclose(dynamics.cartesian_from_state(x), truth, atol=1e-3)
    assert fmap.reinit_counts == {"neighbours": 1, "gps": 0}


def _lose_and_return(min_neighbours: int, n_shared: int, move=(6.0, 4.0, 0.0),
                     lost_std: float = 1e-6):
    """Feature 0 is lost after an image shared with features 1..n_shared, the camera moves by
    `move`, and feature 0 comes back beside exactly those n_shared neighbours (all estimates
    exact, but feature 0's inverse depth, of standard deviation lost_std). Returns the map, the
    report of the image it comes back in, and its (x, P) just before it does."""
    rng = np.random.default_rng(7)
    features = np.column_stack([rng.uniform(-10, 10, (n_shared + 1, 2)),
                                rng.uniform(0, 15, n_shared + 1)])
    ids = list(range(n_shared + 1))
    fmap = FeatureMap(MapConfig(min_neighbours=min_neighbours), NOISE)
    p0 = np.array([0.0, 0.0, 32.0])
    feed(fmap, ids, p0, features)
    set_exact(fmap, ids, p0, features)
    fmap.P[fmap.index_of(0), 3, 3] = lost_std**2
    feed(fmap, ids, p0, features, dt=1e-9)      # the snapshot holds these estimates
    p1 = p0 + np.asarray(move)
    feed(fmap, ids[1:], p1, features, dt=1e-9)
    set_exact(fmap, ids[1:], p1, features)
    before = fmap.camera_estimate([0])
    return fmap, feed(fmap, ids, p1, features, dt=1e-9), before, features, p1


@pytest.mark.parametrize("n_shared,method", [(3, "neighbours"), (2, "gps")])
def test_exactly_n_neighbours_are_enough(n_shared, method):
    """Alg. 2: at least N neighbours tracked in the current image re-initialise by (16)."""
    _, report, _, _, _ = _lose_and_return(min_neighbours=3, n_shared=n_shared)
    (event,) = report.reinitialised
    assert (event.method, event.neighbours_used) == (method, n_shared)


def test_reinitialisation_by_16_is_the_old_estimate_moved_with_both_covariances():
    """(16): p = p_old + new_T_old with covariance Sigma_old + new_Sigma_old, then the image's
    bearing update (Alg. 2 line 13). The neighbours are exact at both images (std 1e-6 m), so
    new_T_old is the camera's move and new_Sigma_old is negligible beside Sigma_old."""
    fmap, report, (x_old, P_old), features, p1 = _lose_and_return(3, 4, lost_std=0.01)
    assert report.reinitialised[0].method == "neighbours"
    p_old, cov_old = cartesian_estimate(x_old, P_old)
    T = frames.world_to_camera(np.array([0.0, 0.0, 32.0]) - p1)
    x_exp, P_exp = state_estimate(p_old + T, cov_old)
    x_exp, P_exp = ekf.update(x_exp, P_exp, cam.true_bearings(p1, features[[0]]), NOISE)
    x_new, P_new = fmap.camera_estimate([0])
    np.testing.assert_allclose(x_new, x_exp, rtol=0, atol=1e-6)
    np.testing.assert_allclose(P_new, P_exp, rtol=1e-3, atol=1e-12)


def test_a_feature_back_in_the_same_view_keeps_its_depth_uncertainty():
    """The camera did not move: (16) translates by nothing and the bearing says nothing about
    depth, so a feature whose depth was uncertain comes back as uncertain, not with the
    certainty of its (exact) neighbours."""
    fmap, report, (x_old, P_old), _, _ = _lose_and_return(3, 4, move=(0.0, 0.0, 0.0),
                                                         lost_std=0.01)
    assert report.reinitialised[0].method == "neighbours"
    _, P_new = fmap.camera_estimate([0])
    assert P_old[0, 3, 3] == pytest.approx(1e-4, rel=0.01)
    assert P_new[0, 3, 3] == pytest.approx(P_old[0, 3, 3], rel=0.01)


@pytest.mark.parametrize("fusion", ["latest", "information"])
def test_world_fusion_counts_the_gps_covariance(fusion):
    """wnsUpdate: each image observes the feature at c_GPS + R p_c with covariance
    R Sigma_c R^T + N_GPS; one image of an exactly known point leaves the GPS covariance. A
    second image replaces it ("latest", the paper's) or, as if independent, halves it
    ("information")."""
    features = np.array([[3.0, -2.0, 6.0]])
    fmap = FeatureMap(MapConfig(world_fusion=fusion), NOISE)
    pos = np.array([0.0, 0.0, 32.0])
    feed(fmap, [0], pos, features)
    fmap.world_info[:] = 0.0
    fmap.world_eta[:] = 0.0
    set_exact(fmap, [0], pos, features, std=1e-6)
    feed(fmap, [0], pos, features, dt=1e-9)
    _, p, cov = fmap.world_estimate()
    np.testing.assert_allclose(cov[0], GPS_COV, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(p[0], features[0], atol=1e-3)
    feed(fmap, [0], pos, features, gps=pos + 1.0, dt=1e-9)
    _, p, cov = fmap.world_estimate()
    if fusion == "information":
        np.testing.assert_allclose(cov[0], GPS_COV / 2, rtol=1e-4, atol=1e-9)
        np.testing.assert_allclose(p[0], features[0] + 0.5, atol=1e-3)
    else:
        np.testing.assert_allclose(cov[0], GPS_COV, rtol=1e-4, atol=1e-9)
        np.testing.assert_allclose(p[0], features[0] + 1.0, atol=1e-3)


def test_reentry_without_enough_neighbours_falls_back_to_gps():
    features = np.array([[0, 0, 5.0], [5, 0, 3.0], [0, 5, 1.0]])
    fmap = FeatureMap(MapConfig(min_neighbours=3), NOISE)
    p0 = np.array([0.0, 0.0, 32.0])
    feed(fmap, [0, 1, 2], p0, features)
    feed(fmap, [1, 2], p0, features)
    report = feed(fmap, [0, 1, 2], p0, features)
    (event,) = report.reinitialised
    assert event.method == "gps" and event.neighbours_used == 2
    x, P = fmap.camera_estimate([0])
    # the GPS re-initialisation carries the GPS covariance: the depth is uncertain by metres
    J = dynamics.cartesian_jacobian(x)
    cov = J @ P @ J.transpose(0, 2, 1)
    assert np.trace(cov[0]) > 1.0


def test_gps_only_baseline_never_uses_neighbours():
    features = np.array([[0, 0, 5.0], [5, 0, 3.0], [0, 5, 1.0], [-5, 0, 7.0], [0, -5, 2.0]])
    fmap = FeatureMap(MapConfig(min_neighbours=1, use_neighbours=False), NOISE)
    p0 = np.array([0.0, 0.0, 32.0])
    feed(fmap, range(5), p0, features)
    feed(fmap, [1, 2, 3, 4], p0, features)
    report = feed(fmap, range(5), p0, features)
    assert [e.method for e in report.reinitialised] == ["gps"]


def test_information_fusion_averages_white_gps_noise():
    rng = np.random.default_rng(2)
    features = np.array([[3.0, -2.0, 6.0]])
    fmap = FeatureMap(MapConfig(world_fusion="information"), NOISE)
    pos = np.array([0.0, 0.0, 32.0])
    feed(fmap, [0], pos, features)
    errors = []
    for k in range(400):
        set_exact(fmap, [0], pos, features, std=1e-3)
        gps = pos + rng.normal(0.0, np.sqrt(7.5), 3)
        feed(fmap, [0], pos, features, gps=gps, dt=1e-9)
        if k in (9, 399):
            _, p, cov = fmap.world_estimate()
            errors.append(float(np.linalg.norm(p[0] - features[0])))
    assert errors[1] < 0.6  # 400 fixes: sigma sqrt(3 * 7.5 / 400) = 0.24 m
    assert errors[1] < errors[0]
    _, _, cov = fmap.world_estimate()
    assert np.all(np.linalg.eigvalsh(cov[0]) > 0)


def test_storage_grows_and_old_snapshots_are_released():
    fmap = FeatureMap(MapConfig(), NOISE, capacity=2)
    rng = np.random.default_rng(3)
    features = np.column_stack([rng.uniform(-10, 10, (40, 2)), rng.uniform(0, 15, 40)])
    pos = np.array([0.0, 0.0, 32.0])
    for start in range(0, 40, 8):
        feed(fmap, range(start, start + 8), pos, features)
    assert len(fmap) == 40
    assert len(fmap.snapshots) <= 5
    for _ in range(20):
        feed(fmap, range(32, 40), pos, features)
    assert len(fmap.snapshots) <= 5  # one per distinct last-tracked image
    ids, p, _ = fmap.world_estimate()
    assert ids.tolist() == list(range(40))
    assert np.all(np.isfinite(p))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_estimator_node_ignores_non_finite_telemetry(bad):
    from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode

    node = EstimatorNode(EstimatorConfig())
    node.on_velocity(0.0, np.array([bad, 0.0, 0.0]))
    node.on_gps(0.0, np.array([0.0, bad, 32.0]))
    node.on_command(0.0, np.array([bad, 1.0]))
    features = np.array([[0, 0, 5.0], [5, 0, 3.0]])
    s = cam.true_bearings(np.array([0, 0, 32.0]), features)
    out = node.on_frame(0.1, np.array([0, 1]), s)
    assert np.all(np.isfinite(out.f_a))
    assert np.all(np.isfinite(node.map.x[:2]))


def test_common_rows_matches_a_plain_lookup():
    from activeteleop.services.estimator.feature_map import _common_rows

    rng = np.random.default_rng(4)
    for _ in range(50):
        now = rng.choice(60, size=rng.integers(0, 20), replace=False)
        snap = rng.choice(60, size=rng.integers(0, 20), replace=False)
        order = np.argsort(now)
        rows_now, rows_then = _common_rows(now[order], order, snap)
        where = {int(f): k for k, f in enumerate(now)}
        expected = [(where[int(f)], j) for j, f in enumerate(snap) if int(f) in where]
        assert list(zip(rows_now.tolist(), rows_then.tolist(), strict=True)) == expected


def test_gps_reinitialisation_maps_the_world_estimate_into_the_camera():
    """updateGPS (Alg. 2 line 22): p_c = R (p_W - c_GPS) with covariance R Sigma_W R^T +
    Sigma_GPS; a point the GPS puts behind the camera is kept 1 m in front of it."""
    features = np.array([[3.0, -2.0, 6.0]])
    fmap = FeatureMap(MapConfig(), NOISE)
    pos = np.array([1.0, 1.0, 32.0])
    feed(fmap, [0], pos, features)
    _, p_w, cov_w = fmap.world_estimate()
    camera = np.array([-4.0, 2.0, 30.0])
    gps_cov = np.diag([7.5, 6.0, 9.0])
    p_c, cov_c = fmap._from_world(0, camera, gps_cov)
    np.testing.assert_allclose(p_c, frames.world_to_camera(p_w[0] - camera), atol=1e-12)
    R = frames.R_CAMERA_FROM_WORLD
    np.testing.assert_allclose(cov_c, R @ cov_w[0] @ R.T + gps_cov, rtol=1e-12)
    below = np.array([p_w[0][0], p_w[0][1], p_w[0][2] - 0.3])     # 0.3 m under the point
    p_c, _ = fmap._from_world(0, below, gps_cov)
    assert p_c[2] == 1.0


def test_features_added_after_the_storage_grew_start_from_no_world_information():
    """A feature's first image gives it exactly one world observation, (R Sigma_c R^T +
    N_GPS), also in rows the storage grew for."""
    fmap = FeatureMap(MapConfig(), NOISE, capacity=1)
    rng = np.random.default_rng(6)
    features = np.column_stack([rng.uniform(-10, 10, (9, 2)), rng.uniform(0, 15, 9)])
    pos = np.array([0.0, 0.0, 32.0])
    feed(fmap, [0], pos, features)
    feed(fmap, range(9), pos, features)                     # rows 1..8 are new storage
    x, P = fmap.camera_estimate(range(1, 9))
    _, cov_c = cartesian_estimate(x, P)
    R = frames.R_WORLD_FROM_CAMERA
    _, _, cov = fmap.world_estimate()
    np.testing.assert_allclose(cov[1:], R @ cov_c @ R.T + GPS_COV, rtol=1e-9)


def test_reinitialisation_by_16_adds_the_translations_covariance():
    """With uncertain neighbours (std 0.3 m) Sigma_old + new_Sigma_old differs from either
    alone; the map's re-initialised estimate is (16) followed by the image's bearing update."""
    rng = np.random.default_rng(7)
    features = np.column_stack([rng.uniform(-10, 10, (5, 2)), rng.uniform(0, 15, 5)])
    fmap = FeatureMap(MapConfig(min_neighbours=3), NOISE)
    p0 = np.array([0.0, 0.0, 32.0])
    feed(fmap, range(5), p0, features)
    set_exact(fmap, range(5), p0, features, std=0.3)
    feed(fmap, range(5), p0, features, dt=1e-9)
    snapshot = fmap.snapshots[int(fmap.snapshot_of[fmap.index_of(0)])]
    p1 = p0 + np.array([6.0, 4.0, 0.0])
    feed(fmap, [1, 2, 3, 4], p1, features, dt=1e-9)
    set_exact(fmap, [1, 2, 3, 4], p1, features, std=0.3)
    x_old, P_old = fmap.camera_estimate([0])
    report = feed(fmap, range(5), p1, features, dt=1e-9)
    assert report.reinitialised[0].method == "neighbours"
    x_now, P_now = fmap.camera_estimate([1, 2, 3, 4])   # (16) uses them after their update
    p_now, cov_now = cartesian_estimate(x_now, P_now)
    rows = [snapshot.ids.tolist().index(i) for i in (1, 2, 3, 4)]
    T, cov_T = neighbour_translation(p_now, cov_now, snapshot.p[rows], snapshot.cov[rows])
    p_old, cov_old = cartesian_estimate(x_old, P_old)
    assert np.abs(cov_T).max() > 0.01 * np.abs(cov_old).max()       # not negligible
    x_exp, P_exp = state_estimate(p_old + T, cov_old + cov_T)
    x_exp, P_exp = ekf.update(x_exp, P_exp, cam.true_bearings(p1, features[[0]]), NOISE)
    x_new, P_new = fmap.camera_estimate([0])
    np.testing.assert_allclose(x_new, x_exp, rtol=0, atol=1e-9)
    np.testing.assert_allclose(P_new, P_exp, rtol=1e-6, atol=1e-15)


def test_reinitialisations_are_counted_per_method():
    features = np.array([[0, 0, 5.0], [5, 0, 3.0], [0, 5, 1.0]])
    fmap = FeatureMap(MapConfig(min_neighbours=3), NOISE)
    p0 = np.array([0.0, 0.0, 32.0])
    for _ in range(3):
        feed(fmap, [0, 1, 2], p0, features)
        feed(fmap, [1, 2], p0, features)
    feed(fmap, [0, 1, 2], p0, features)
    assert fmap.reinit_counts == {"neighbours": 0, "gps": 3}


def test_the_ekf_step_of_a_tracked_feature_uses_the_velocity_covariance_given():
    """Alg. 2 line 13 with the image's velocity covariance (N_v / n from the node), not the
    map's own noise model."""
    features = np.array([[0, 0, 5.0], [5, 0, 3.0]])
    fmap = FeatureMap(MapConfig(), NOISE)
    pos = np.array([0.0, 0.0, 32.0])
    feed(fmap, [0, 1], pos, features)
    x0, P0 = fmap.camera_estimate([0, 1])
    v = np.array([1.0, 0.5, 0.0])
    v_cov = np.diag([0.02, 0.03, 0.01])
    s = cam.true_bearings(pos + v * 0.1, features)
    fmap.update(np.array([0, 1]), s, frames.world_to_camera(v), np.zeros(3), 0.1, v_cov, pos,
                GPS_COV)
    noise = ekf.EKFNoise(velocity_cov=v_cov, rate_cov=np.zeros((3, 3)),
                         bearing_std=NOISE.bearing_std)
    x, P = ekf.predict(x0, P0, frames.world_to_camera(v), np.zeros(3), 0.1, noise)
    x, P = ekf.update(x, P, s, noise)
    x_map, P_map = fmap.camera_estimate([0, 1])
    np.testing.assert_allclose(x_map, x, atol=1e-12)
    np.testing.assert_allclose(P_map, P, rtol=1e-9, atol=1e-18)


def test_an_unknown_world_fusion_is_refused_by_name():
    with pytest.raises(ValueError, match="MapConfig.world_fusion .* not 'average'"):
        MapConfig(world_fusion="average")


def test_information_fusion_starts_every_new_row_from_no_information():
    """Rows added after the storage grew carry no information before their first image: one
    image of an exactly known point leaves exactly the GPS covariance in information form."""
    features = np.array([[3.0, -2.0, 6.0], [1.0, 1.0, 2.0], [-2.0, 0.0, 4.0]])
    fmap = FeatureMap(MapConfig(world_fusion="information"), NOISE, capacity=1)
    pos = np.array([0.0, 0.0, 32.0])
    feed(fmap, [0], pos, features)
    feed(fmap, [0, 1, 2], pos, features, dt=1e-9)       # grows: rows 1 and 2 are new
    _, _, cov = fmap.world_estimate()
    assert fmap.ids.shape[0] >= 3
    for row in (1, 2):
        info = np.linalg.inv(cov[row])
        p_c, cov_c = cartesian_estimate(fmap.x[row:row + 1], fmap.P[row:row + 1])
        R = frames.R_WORLD_FROM_CAMERA
        expected = np.linalg.inv(R @ cov_c[0] @ R.T + GPS_COV)
        np.testing.assert_allclose(info, expected, rtol=1e-9)
