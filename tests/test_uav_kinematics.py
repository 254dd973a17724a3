"""The simulated UAV of (8) and its optional tracking error (services/uav_sim/kinematics.py)."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.uav_sim.kinematics import UAV, UAVConfig


def fly(config: UAVConfig, seconds: float, setpoint=(1.0, 0.0), dt: float = 1e-3) -> np.ndarray:
    uav = UAV(config, np.random.default_rng(4))
    errors = []
    for k in range(round(seconds / dt)):
        uav.command(np.array(setpoint), k * dt)
        uav.step(k * dt, dt)
        errors.append(uav.velocity - uav.setpoint)
    return np.array(errors)


def test_by_default_the_uav_flies_its_setpoint_exactly():
    assert np.all(fly(UAVConfig(), 1.0) == 0.0)


def test_the_tracking_error_has_the_stated_spread_and_correlation_time():
    """A Gauss-Markov error per axis: standard deviation tracking_std, and an autocorrelation
    of exp(-1) at one correlation time."""
    config = UAVConfig(tracking_std=0.1, tracking_time_s=0.05)
    d = fly(config, 60.0)[:, 0]
    assert d.std() == pytest.approx(0.1, rel=0.1)
    lag = 50                                   # 50 ms at 1 kHz
    rho = np.corrcoef(d[:-lag], d[lag:])[0, 1]
    assert rho == pytest.approx(np.exp(-1.0), abs=0.08)


def test_the_position_integrates_the_flown_velocity_and_the_time_out_zeroes_the_setpoint():
    uav = UAV(UAVConfig(tracking_std=0.2, tracking_time_s=0.1), np.random.default_rng(5))
    uav.command(np.array([2.0, 0.0]), 0.0)
    start = uav.xy.copy()
    flown = np.zeros(2)
    for k in range(1000):
        uav.step(k * 1e-3, 1e-3)
        flown += uav.velocity * 1e-3
    np.testing.assert_allclose(uav.xy - start, flown, atol=1e-12)
    assert np.all(uav.setpoint == 0.0)          # no command for longer than 0.5 s
    assert np.any(uav.velocity != 0.0)          # but the error still moves it
