"""The simulated operator: impedance, acceptance of the cue, and the intentions."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.operator.arm import (
    ArmParams,
    HumanArm,
    ReleasedMaster,
    WanderIntention,
    WaypointIntention,
)


class Constant:
    def __init__(self, v):
        self.v = np.asarray(v, dtype=float)

    def velocity(self, t, uav_xy):
        return self.v


def stylus(x, y):
    x_m = np.zeros(6)
    x_m[:2] = x, y
    return x_m


def test_impedance_pulls_toward_the_plan_and_holds_the_other_dofs():
    arm = HumanArm(ArmParams(acceptance=0.0), Constant([1.0, 0.0]), velocity_scale=50.0)
    x_m = stylus(0.0, 0.01)
    x_m[3] = 0.1
    f = arm.force(0.0, x_m, np.zeros(6), np.zeros(2))
    np.testing.assert_allclose(f[:2], 60.0 * (np.array([0.02, 0.0]) - x_m[:2]))
    assert f[3] == pytest.approx(-200.0 * 0.1)
    assert np.all(f[[2, 4, 5]] == 0.0)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_acceptance_keeps_the_speed_and_turns_the_heading(alpha):
    arm = HumanArm(ArmParams(acceptance=alpha), Constant([2.0, 0.0]), velocity_scale=50.0)
    v = arm.intended_velocity(0.0, stylus(0.0, 0.03), np.zeros(2))
    assert np.linalg.norm(v) == pytest.approx(2.0)
    expected_angle = {0.0: 0.0, 0.5: np.pi / 4, 1.0: np.pi / 2}[alpha]
    assert np.arctan2(v[1], v[0]) == pytest.approx(expected_angle)


def test_acceptance_outside_the_unit_interval_is_refused():
    with pytest.raises(ValueError, match="acceptance"):
        ArmParams(acceptance=1.5)


def test_released_master_applies_no_force():
    assert np.all(ReleasedMaster().force(1.0, stylus(0.1, 0.1), np.ones(6), np.zeros(2)) == 0)


def test_wander_is_seeded_ramped_and_bounded():
    a = WanderIntention(np.random.default_rng(1))
    b = WanderIntention(np.random.default_rng(1))
    ts = np.arange(0.0, 120.0, 0.1)
    va = np.array([a.velocity(t, np.zeros(2)) for t in ts])
    vb = np.array([b.velocity(t, np.zeros(2)) for t in ts])
    np.testing.assert_array_equal(va, vb)
    assert np.all(va[0] == 0.0)
    assert np.sqrt(np.mean(np.sum(va[50:] ** 2, axis=1))) == pytest.approx(1.0, rel=0.35)
    displacement = np.cumsum(va, axis=0) * 0.1
    assert np.max(np.abs(displacement)) < 40.0


def test_waypoints_are_visited_in_order():
    wp = WaypointIntention(np.array([[10.0, 0.0], [10.0, 10.0]]), speed=3.0, switch_radius=1.0)
    xy = np.zeros(2)
    for _ in range(2000):
        xy = xy + wp.velocity(0.0, xy) * 0.01
    assert wp.index == 1
    np.testing.assert_allclose(xy, [10.0, 10.0], atol=0.05)
