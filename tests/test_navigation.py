"""The navigation filter (services/estimator/navigation.py) against its own model and the UAV."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from activeteleop.services.estimator.navigation import NavigationConfig, NavigationFilter

RUNS = 60
RATE_HZ = 1000
GPS_EVERY = 100


def nees_band(dof_total: int) -> tuple[float, float]:
    lo, hi = chi2.ppf([0.025, 0.975], dof_total)
    return float(lo), float(hi)


def command_at(t: float) -> np.ndarray:
    """A planar command that accelerates, turns and stops: 0 -> 1.5 m/s -> 0."""
    speed = 1.5 * math.sin(math.pi * t / 3.0) ** 2
    return speed * np.array([math.cos(0.4 * t), math.sin(0.4 * t)])


def simulate(config: NavigationConfig, rng: np.random.Generator, duration_s: float,
             truth: NavigationConfig | None) -> tuple[np.ndarray, np.ndarray, float]:
    """One run of the filter with `config`; the truth's tracking error d is the Gauss-Markov
    process of `truth` (the filter's own model if truth is config), or zero (the UAV of (8)) if
    truth is None. Returns the position error (2,), the velocity error (3,) and the NEES of the
    horizontal position and the velocity (5 dof) at the end."""
    nav = NavigationFilter(config)
    p = np.array([3.0, -2.0])
    dt = 1.0 / RATE_HZ
    d = np.zeros(3)
    if truth is not None:
        d = rng.normal(0.0, truth.tracking_std, 3)
        a = math.exp(-dt / truth.tracking_time_s)
        q = truth.tracking_std**2 * (1.0 - a * a)
    v_cmd = command_at(0.0)
    for k in range(round(duration_s * RATE_HZ) + 1):
        t = k * dt
        if k:
            p = p + dt * (v_cmd + d[:2])
            if truth is not None:
                d = a * d + rng.normal(0.0, math.sqrt(q), 3)
        v_cmd = command_at(t)
        nav.command(t, v_cmd)
        v_true = np.append(v_cmd, 0.0) + d
        nav.velocity(t, v_true + rng.normal(0.0, math.sqrt(config.velocity_cov), 3))
        if k % GPS_EVERY == 0:
            gps = np.append(p, config.altitude) + rng.normal(0.0, math.sqrt(config.gps_cov), 3)
            nav.gps(t, gps)
    position, position_cov, velocity, velocity_cov = nav.estimate()
    e_p = position[:2] - p
    e_v = velocity - v_true
    nees = float(e_p @ np.linalg.solve(position_cov[:2, :2], e_p)
                 + e_v @ np.linalg.solve(velocity_cov, e_v))
    return e_p, e_v, nees


def test_the_filter_is_consistent_with_its_own_model():
    """Monte Carlo of the filter's model: the summed NEES (2 position + 3 velocity dof per run)
    lies in its chi^2 95 % band."""
    config = NavigationConfig(tracking_std=0.2, tracking_time_s=0.3)
    rng = np.random.default_rng(7)
    total = sum(simulate(config, rng, 3.0, config)[2] for _ in range(RUNS))
    lo, hi = nees_band(5 * RUNS)
    assert lo < total < hi, (lo, total, hi)


def test_the_filter_told_too_little_tracking_noise_is_overconfident():
    """Negative control: the truth departs 4x more than the filter is told."""
    told = NavigationConfig(tracking_std=0.05, tracking_time_s=0.3)
    truth = NavigationConfig(tracking_std=0.2, tracking_time_s=0.3)
    rng = np.random.default_rng(8)
    total = sum(simulate(told, rng, 2.0, truth)[2] for _ in range(RUNS // 2))
    _, hi = nees_band(5 * (RUNS // 2))
    assert total > hi


def test_on_the_uav_of_8_the_velocity_is_known_far_better_than_one_image_averages_it():
    """The UAV flies the command exactly (d = 0): the default filter's velocity error is far
    below the per-image average of the 1 kHz samples (0.12 m/s per axis) and within its own
    covariance (d = 0 is inside the model, so the filter is pessimistic, not overconfident: mean
    NEES below its 5 dof), and the position averages the GPS noise (sqrt 7.5 = 2.7 m per fix).
    Measured: velocity RMS 0.012 m/s, position RMS 0.34 m, mean NEES 1.7."""
    config = NavigationConfig()
    rng = np.random.default_rng(9)
    runs = [simulate(config, rng, 5.0, None) for _ in range(20)]
    e_v = np.array([r[1] for r in runs])
    e_p = np.array([r[0] for r in runs])
    assert np.sqrt(np.mean(e_v**2)) < 0.03
    assert np.sqrt(np.mean(e_p**2)) < 0.6
    assert np.mean([r[2] for r in runs]) < 5.0


def test_an_old_command_counts_as_zero_like_the_uavs_hover_rule():
    nav = NavigationFilter(NavigationConfig(command_timeout_s=0.5))
    nav.command(0.0, np.array([2.0, 0.0]))
    nav.velocity(0.1, np.array([2.0, 0.0, 0.0]))
    assert nav.velocity_estimate()[0][0] == pytest.approx(2.0, abs=0.05)
    nav.velocity(0.5, np.array([2.0, 0.0, 0.0]))           # 0.5 s old: still in force
    assert nav.estimate()[2][0] == pytest.approx(2.0, abs=0.05)
    x_before = nav.estimate()[0][0]
    nav.velocity(0.7, np.zeros(3))
    assert nav.velocity_estimate()[0][0] == pytest.approx(0.0, abs=0.05)
    assert nav.estimate()[2][0] == pytest.approx(0.0, abs=0.05)
    assert nav.estimate()[0][0] == pytest.approx(x_before, abs=0.05)   # 0.2 s at ~0 m/s


def test_a_gps_fix_moves_the_position_by_its_gain_and_an_earlier_time_does_not_predict():
    nav = NavigationFilter(NavigationConfig(initial_position_cov=7.5, gps_cov=7.5))
    nav.velocity(0.0, np.zeros(3))
    nav.gps(0.0, np.array([10.0, 4.0, 99.0]))
    position, cov, _, _ = nav.estimate()
    assert position[:2] == pytest.approx([5.0, 2.0])     # equal prior and fix variance
    assert position[2] == 32.0                           # the height is known, not measured
    assert cov[0, 0] == pytest.approx(3.75) and cov[2, 2] == 0.0
    nav.predict(-1.0)
    assert nav.estimate()[0] == pytest.approx(position)


@pytest.mark.parametrize("field", ["velocity_cov", "gps_cov", "tracking_std", "tracking_time_s"])
def test_a_non_positive_noise_is_refused_by_name(field):
    with pytest.raises(ValueError, match=field):
        NavigationConfig(**{field: 0.0})


def _reference_filters(config: NavigationConfig) -> tuple[list, object]:
    """filterpy KalmanFilters of the same model: (p, d) for x and y, and d_z alone."""
    from filterpy.kalman import KalmanFilter

    horizontal = []
    for _ in range(2):
        kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        kf.x = np.array([[0.0], [0.0]])
        kf.P = np.diag([config.initial_position_cov, config.tracking_std**2])
        horizontal.append(kf)
    vertical = KalmanFilter(dim_x=1, dim_z=1)
    vertical.x = np.array([[0.0]])
    vertical.P = np.array([[config.tracking_std**2]])
    return horizontal, vertical


def test_the_filter_equals_filterpys_kalman_filter_of_the_same_model():
    """Random commands, velocity samples and GPS fixes at random intervals (up to 0.2 s, and
    repeated stamps): state and covariance equal filterpy's KalmanFilter (F = [[1, dt], [0, a]],
    B = [dt, 0] for the command, Q = diag(0, sigma^2 (1 - a^2))) to rounding. (No command
    time-out here: the reference has none; its own test is below.)"""
    config = NavigationConfig(tracking_std=0.3, tracking_time_s=0.15, initial_position_cov=50.0,
                              command_timeout_s=1e9)
    nav = NavigationFilter(config)
    horizontal, vertical = _reference_filters(config)
    rng = np.random.default_rng(11)
    t, last, v_cmd = 0.0, None, np.zeros(2)
    for _ in range(400):
        t += float(rng.choice([0.0, rng.uniform(0.0, 0.2)]))
        if last is not None and t > last:
            dt = t - last
            a = math.exp(-dt / config.tracking_time_s)
            q = config.tracking_std**2 * (1.0 - a * a)
            for axis, kf in enumerate(horizontal):
                kf.predict(u=np.array([[v_cmd[axis]]]), B=np.array([[dt], [0.0]]),
                           F=np.array([[1.0, dt], [0.0, a]]), Q=np.diag([0.0, q]))
            vertical.predict(F=np.array([[a]]), Q=np.array([[q]]))
        last = t if last is None else max(last, t)
        kind = rng.choice(["command", "velocity", "gps"])
        if kind == "command":
            v_cmd = rng.normal(0.0, 1.0, 2)
            nav.command(t, v_cmd)
        elif kind == "velocity":
            z = rng.normal(0.0, 1.0, 3)
            nav.velocity(t, z)
            for axis, kf in enumerate(horizontal):
                kf.update(np.array([[z[axis] - v_cmd[axis]]]), R=config.velocity_cov,
                          H=np.array([[0.0, 1.0]]))
            vertical.update(np.array([[z[2]]]), R=config.velocity_cov, H=np.array([[1.0]]))
        else:
            z = rng.normal(0.0, 5.0, 3)
            nav.gps(t, z)
            for axis, kf in enumerate(horizontal):
                kf.update(np.array([[z[axis]]]), R=config.gps_cov, H=np.array([[1.0, 0.0]]))
    position, position_cov, velocity, velocity_cov = nav.estimate()
    for axis, kf in enumerate(horizontal):
        assert position[axis] == pytest.approx(kf.x[0, 0], rel=1e-9, abs=1e-9)
        assert velocity[axis] == pytest.approx(v_cmd[axis] + kf.x[1, 0], rel=1e-9, abs=1e-9)
        np.testing.assert_allclose([position_cov[axis, axis], velocity_cov[axis, axis]],
                                   [kf.P[0, 0], kf.P[1, 1]], rtol=1e-9)
    assert velocity[2] == pytest.approx(vertical.x[0, 0], abs=1e-12)
    assert velocity_cov[2, 2] == pytest.approx(vertical.P[0, 0], rel=1e-9)
    v, var_h, var_z = nav.velocity_estimate()
    np.testing.assert_allclose(v, velocity)
    assert (var_h, var_z) == (velocity_cov[0, 0], velocity_cov[2, 2])


def test_before_any_input_the_filter_reads_at_rest_at_the_flight_height_position_unknown():
    nav = NavigationFilter(NavigationConfig(initial_position_cov=1e6))
    position, position_cov, velocity, velocity_cov = nav.estimate()
    np.testing.assert_array_equal(position, [0.0, 0.0, 32.0])
    np.testing.assert_array_equal(velocity, np.zeros(3))
    assert position_cov[0, 0] == 1e6 and velocity_cov[0, 0] == 0.05**2
    v, var_h, var_z = nav.velocity_estimate()
    np.testing.assert_array_equal(v, np.zeros(3))
    assert var_h == var_z == 0.05**2
