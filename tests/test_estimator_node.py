"""The estimator node (Alg. 1, UAV side): its velocity input (the navigation filter's, or the
paper's averaged samples with dead reckoning between GPS fixes), and the weights (6) of the
assistive force."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.protocol import frames
from activeteleop.services.estimator import active, ekf
from activeteleop.services.estimator.feature_map import FeatureMap
from activeteleop.services.estimator.navigation import NavigationFilter
from activeteleop.services.estimator.node import EstimatorConfig, EstimatorNode
from activeteleop.services.uav_sim import camera as cam

FEATURES = np.array([[0.0, 0.0, 5.0], [5.0, 0.0, 3.0], [0.0, 5.0, 1.0], [-4.0, -3.0, 7.0]])
IDS = np.arange(4)


def test_dead_reckoning_moves_the_camera_with_the_measured_velocity():
    """Between GPS fixes the camera position is the last fix plus the integral of the measured
    velocity; its variance grows by N_v dt^2 per sample. A new fix restarts both."""
    config = EstimatorConfig(velocity_input="measured")
    node = EstimatorNode(config)
    gps = np.array([1.0, 2.0, 32.0])
    node.on_gps(0.0, gps)
    v = np.array([1.0, -0.5, 0.2])
    times = np.arange(201) * 0.005
    for t in times:
        node.on_velocity(float(t), v)
    position, cov = node.camera_position()
    np.testing.assert_allclose(position, gps + v * 1.0, atol=1e-12)
    expected_var = config.gps_cov + config.velocity_cov * 200 * 0.005**2
    np.testing.assert_allclose(cov, np.eye(3) * expected_var, rtol=1e-12)
    node.on_gps(1.0, gps + 3.0)
    position, cov = node.camera_position()
    np.testing.assert_allclose(position, gps + 3.0)
    np.testing.assert_allclose(cov, np.eye(3) * config.gps_cov)


@pytest.mark.parametrize("source", ["navigation", "measured"])
def test_without_a_fix_the_horizontal_position_is_unknown(source):
    _, cov = EstimatorNode(EstimatorConfig(velocity_input=source)).camera_position()
    assert np.all(np.diag(cov)[:2] >= 1e6)


def _reference_map(config: EstimatorConfig) -> FeatureMap:
    noise = ekf.EKFNoise(velocity_cov=config.velocity_cov * np.eye(3),
                         rate_cov=np.zeros((3, 3)), bearing_std=config.bearing_std)
    return FeatureMap(config.map, noise)


@pytest.mark.parametrize("n_samples", [1, 10])
def test_the_ekf_gets_the_mean_velocity_with_covariance_n_v_over_n(n_samples):
    """Alg. 1: the velocity samples since the previous image are averaged, and the EKF input
    covariance is N_v / n (n independent samples)."""
    config = EstimatorConfig(velocity_input="measured")
    node = EstimatorNode(config)
    reference = _reference_map(config)
    p0 = np.array([0.0, 0.0, 32.0])
    gps_cov = np.eye(3) * 1e6
    s0 = cam.true_bearings(p0, FEATURES)
    node.on_frame(5.0, IDS, s0)
    reference.update(IDS, s0, np.zeros(3), np.zeros(3), 0.0, np.eye(3) * config.velocity_cov,
                     np.zeros(3), gps_cov)
    rng = np.random.default_rng(5)
    samples = np.array([1.0, 0.5, 0.0]) + rng.normal(0.0, 0.3, (n_samples, 3))
    for k, v in enumerate(samples):
        node.on_velocity(5.0 + 0.01 * (k + 1), v)
    p1 = p0 + samples.mean(axis=0) * 0.1
    s1 = cam.true_bearings(p1, FEATURES)
    node.on_frame(5.1, IDS, s1)
    v_cov = np.eye(3) * config.velocity_cov / n_samples
    reference.update(IDS, s1, frames.world_to_camera(samples.mean(axis=0)), np.zeros(3),
                     5.1 - 5.0, v_cov, np.zeros(3), gps_cov)
    np.testing.assert_allclose(node.map.x[:4], reference.x[:4], rtol=0, atol=1e-12)
    np.testing.assert_allclose(node.map.P[:4], reference.P[:4], rtol=1e-9, atol=1e-15)


def test_with_no_new_sample_the_last_velocity_is_used_at_full_covariance():
    config = EstimatorConfig(velocity_input="measured")
    node = EstimatorNode(config)
    reference = _reference_map(config)
    p0 = np.array([0.0, 0.0, 32.0])
    s0 = cam.true_bearings(p0, FEATURES)
    v = np.array([0.8, -0.3, 0.0])
    node.on_velocity(0.0, v)
    node.on_frame(0.0, IDS, s0)
    node.on_frame(0.1, IDS, s0)                     # no sample between the two images
    for dt in (0.0, 0.1):
        reference.update(IDS, s0, frames.world_to_camera(v), np.zeros(3), dt,
                         np.eye(3) * config.velocity_cov, np.zeros(3), np.eye(3) * 1e6)
    np.testing.assert_allclose(node.map.P[:4], reference.P[:4], rtol=1e-9, atol=1e-15)


def test_the_ekf_predicts_with_the_navigation_filters_velocity_and_the_map_with_its_position():
    """velocity_input "navigation": the EKF input over an image interval is the mean of the
    filter's velocities after each sample, with the mean of their variances (rotated into the
    camera frame), and the camera position is the filter's."""
    config = EstimatorConfig()
    node = EstimatorNode(config)
    nav = NavigationFilter(node.navigation.config)
    reference = _reference_map(config)
    p0 = np.array([0.0, 0.0, 32.0])
    s0 = cam.true_bearings(p0, FEATURES)
    node.on_frame(5.0, IDS, s0)
    position0, position0_cov, _, _ = nav.estimate()
    reference.update(IDS, s0, np.zeros(3), np.zeros(3), 0.0, np.eye(3) * config.velocity_cov,
                     position0, position0_cov)
    rng = np.random.default_rng(6)
    v_cmd = np.array([1.0, 0.5])
    velocities, variances = [], []
    for k in range(10):
        t = 5.0 + 0.01 * (k + 1)
        sample = np.append(v_cmd, 0.0) + rng.normal(0.0, 0.7, 3)
        node.on_command(t, v_cmd)
        nav.command(t, v_cmd)
        node.on_velocity(t, sample)
        nav.velocity(t, sample)
        if k == 4:
            fix = p0 + rng.normal(0.0, 2.7, 3)
            node.on_gps(t, fix)
            nav.gps(t, fix)
        v, var_h, var_z = nav.velocity_estimate()
        velocities.append(v)
        variances.append([var_h, var_h, var_z])
    v_mean = np.mean(velocities, axis=0)
    p1 = p0 + v_mean * 0.1
    s1 = cam.true_bearings(p1, FEATURES)
    node.on_frame(5.1, IDS, s1)
    R = frames.R_CAMERA_FROM_WORLD
    v_cov = R @ np.diag(np.mean(variances, axis=0)) @ R.T
    expected, expected_cov, _, _ = nav.estimate()
    reference.update(IDS, s1, frames.world_to_camera(v_mean), np.zeros(3), 0.1, v_cov,
                     expected, expected_cov)
    np.testing.assert_allclose(node.map.x[:4], reference.x[:4], rtol=0, atol=1e-12)
    np.testing.assert_allclose(node.map.P[:4], reference.P[:4], rtol=1e-9, atol=1e-15)
    position, position_cov = node.camera_position()
    np.testing.assert_allclose(position, expected)
    np.testing.assert_allclose(position_cov, expected_cov)
    _, p_node, cov_node = node.map.world_estimate()      # the map is placed with it
    _, p_ref, cov_ref = reference.world_estimate()
    np.testing.assert_allclose(p_node, p_ref, rtol=1e-9)
    np.testing.assert_allclose(cov_node, cov_ref, rtol=1e-9)
    assert abs(expected[0]) > 0.05                        # a position the test can tell apart
    assert variances[-1][0] < config.velocity_cov / 10    # the command makes it far tighter


def test_the_gradient_weights_are_the_inverse_depth_variances_over_n():
    """(6) with W_i = Var(chi_i) / (reference variance * n): a feature twice as uncertain pulls
    twice as hard, and the weights of n equal features sum to Var / reference."""
    config = EstimatorConfig(weight_reference_var=2e-5)
    node = EstimatorNode(config)
    p0 = np.array([0.0, 0.0, 32.0])
    node.on_frame(0.0, IDS, cam.true_bearings(p0, FEATURES))
    node.on_command(0.0, np.array([1.0, 0.5]))
    node.map.P[:4, 3, 3] = [1e-5, 2e-5, 4e-5, 8e-5]
    x, _ = node.map.camera_estimate(IDS)
    expected = active.planar_gradient(x[:, :3], np.array([1.0, 0.5]),
                                      np.array([1e-5, 2e-5, 4e-5, 8e-5]) / (2e-5 * 4))
    np.testing.assert_allclose(node.gradient(IDS), expected, rtol=1e-12)
    assert not np.allclose(node.gradient(IDS), active.planar_gradient(
        x[:, :3], np.array([1.0, 0.5]), np.full(4, 0.25)))   # the weights matter here
    assert np.array_equal(node.gradient(np.array([], dtype=np.int64)), np.zeros(2))


def test_the_force_is_k_force_scale_times_the_projected_gradient():
    """F_a = k force_scale A J_bar_v (12): orthogonal to v_s, its sign set by k, its size by
    force_scale; the output carries J_bar_v, the map's report and the ids in view."""
    forces = {}
    for gain in (1.0, -1.0):
        node = EstimatorNode(EstimatorConfig(gain=gain, force_scale=75.0, force_limit=1e9))
        node.on_command(0.0, np.array([0.0, 1.0]))
        out = node.on_frame(0.0, IDS, cam.true_bearings(np.array([0.0, 0.0, 32.0]), FEATURES))
        forces[gain] = out.f_a
        np.testing.assert_allclose(out.j_bar, node.gradient(IDS))
        assert out.j_bar[0] != 0.0
        np.testing.assert_allclose(out.f_a, [gain * 75.0 * out.j_bar[0], 0.0], rtol=1e-12)
        assert out.update.new == IDS.tolist()
        assert np.array_equal(out.visible_ids, IDS)
    np.testing.assert_allclose(forces[-1.0], -forces[1.0])


def test_the_force_is_clamped_to_the_device_limit():
    node = EstimatorNode(EstimatorConfig(force_scale=1e6, force_limit=3.3))
    node.on_command(0.0, np.array([0.0, 1.0]))
    out = node.on_frame(0.0, IDS, cam.true_bearings(np.array([0.0, 0.0, 32.0]), FEATURES))
    assert np.linalg.norm(out.f_a) == pytest.approx(3.3)


def test_one_feature_in_view_has_a_gradient():
    node = EstimatorNode(EstimatorConfig())
    node.on_command(0.0, np.array([1.0, 0.0]))
    node.on_frame(0.0, IDS[:1], cam.true_bearings(np.array([3.0, 4.0, 32.0]), FEATURES[:1]))
    assert np.linalg.norm(node.gradient(IDS[:1])) > 0


@pytest.mark.parametrize("bad3,bad2", [([np.nan, 0.0, 0.0], [np.nan, 0.0]),
                                       ([0.0, np.inf, 0.0], [0.0, -np.inf]),
                                       ([1.0, 2.0], [1.0, 2.0, 3.0])])
def test_bad_telemetry_and_commands_are_dropped(bad3, bad2):
    """A non-finite or wrongly shaped sample changes nothing (DESIGN.md: NaN never enters)."""
    node = EstimatorNode(EstimatorConfig())
    node.on_gps(0.0, np.array([1.0, 2.0, 32.0]))
    node.on_velocity(0.0, np.array([1.0, 0.0, 0.0]))
    node.on_command(0.0, np.array([0.5, 0.5]))
    before = node.camera_position()
    node.on_gps(0.5, np.array(bad3))
    node.on_velocity(0.5, np.array(bad3))
    node.on_command(0.5, np.array(bad2))
    after = node.camera_position()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    np.testing.assert_array_equal(node.v_s, [0.5, 0.5])


def test_with_no_sample_in_an_image_interval_the_navigation_velocity_variance_grows():
    node = EstimatorNode(EstimatorConfig())
    p0 = np.array([0.0, 0.0, 32.0])
    for k in range(200):
        node.on_command(k * 1e-3, np.zeros(2))
        node.on_velocity(k * 1e-3, np.zeros(3))
    node.on_frame(0.2, IDS, cam.true_bearings(p0, FEATURES))
    after_samples = node.navigation.velocity_estimate()[1]
    node.on_frame(0.7, IDS, cam.true_bearings(p0, FEATURES))   # telemetry stopped for 0.5 s
    prior = node.navigation.config.tracking_std**2      # what the filter falls back to
    after_gap = node.navigation.velocity_estimate()[1]
    assert after_samples < 0.99 * prior and after_gap == pytest.approx(prior, rel=1e-6)
    assert np.all(np.isfinite(node.map.P[:4]))          # and the EKF was given that variance


def test_the_navigation_filter_is_given_the_estimators_sensor_noise():
    node = EstimatorNode(EstimatorConfig(velocity_cov=0.3, gps_cov=4.0))
    assert (node.navigation.config.velocity_cov, node.navigation.config.gps_cov) == (0.3, 4.0)


def test_an_unknown_velocity_input_is_refused_by_name():
    with pytest.raises(ValueError, match="EstimatorConfig.velocity_input .* not 'gps'"):
        EstimatorConfig(velocity_input="gps")
