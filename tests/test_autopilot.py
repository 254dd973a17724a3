"""The autonomous velocity law (4) and the autopilot node of the Fig. 3 reference run."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from activeteleop.services.autopilot.node import AutopilotConfig, AutopilotNode
from activeteleop.services.estimator.active import autopilot_acceleration

planar = st.tuples(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0)).map(np.array)


def test_at_the_reference_speed_the_velocity_turns_along_the_gradient():
    """kappa = kappa_des: only the second term acts, k2 times the gradient's part orthogonal
    to v, so the velocity turns toward J_v without changing speed."""
    v = np.array([2.0, 0.0])
    acc = autopilot_acceleration(v, np.array([0.4, 3.0]), speed_ref=2.0, k1=1.0, k2=0.5)
    np.testing.assert_allclose(acc, [0.0, 1.5], atol=1e-15)


def test_a_gradient_along_the_velocity_is_projected_out():
    v = np.array([0.0, -1.0])
    acc = autopilot_acceleration(v, np.array([0.0, 7.0]), speed_ref=1.0, k1=1.0, k2=0.5)
    np.testing.assert_allclose(acc, [0.0, 0.0], atol=1e-15)


def test_below_the_reference_speed_the_first_term_speeds_up_along_v():
    """v' = v / ||v||^2 k1 (kappa_des - kappa): from 1 m/s toward 2 m/s, along v."""
    acc = autopilot_acceleration(np.array([1.0, 0.0]), np.zeros(2), speed_ref=2.0, k1=1.0, k2=0.5)
    np.testing.assert_allclose(acc, [1.5, 0.0], atol=1e-15)   # (2 - 0.5) / 1


@given(v=planar, j=planar, speed_ref=st.floats(0.0, 5.0), k1=st.floats(0.0, 3.0),
       k2=st.floats(0.0, 3.0))
def test_the_two_terms_are_decoupled(v, j, speed_ref, k1, k2):
    """The speed term sets kappa' = v^T v' = k1 (kappa_des - kappa) whatever J_v is (the
    gradient term lies in the null space of v^T), and the part of v' orthogonal to v is k2 times
    the gradient's."""
    speed_sq = float(v @ v)
    if speed_sq < 1e-6:
        return
    acc = autopilot_acceleration(v, j, speed_ref, k1, k2)
    kappa, kappa_des = 0.5 * speed_sq, 0.5 * speed_ref**2
    scale = 1.0 + k1 * (kappa_des + kappa) + k2 * np.linalg.norm(j) * np.sqrt(speed_sq)
    assert v @ acc == pytest.approx(k1 * (kappa_des - kappa), abs=1e-12 * scale)
    normal = np.array([-v[1], v[0]]) / np.sqrt(speed_sq)
    assert normal @ acc == pytest.approx(k2 * (normal @ j), abs=1e-12 * (1 + k2 * np.abs(j).sum()))


def test_at_rest_the_law_is_zero():
    assert np.array_equal(autopilot_acceleration(np.zeros(2), np.ones(2), 1.0, 1.0, 0.5),
                          np.zeros(2))


def test_the_autopilot_turns_toward_a_held_gradient_at_constant_speed():
    node = AutopilotNode(AutopilotConfig(k1=1.0, k2=0.5), np.array([1.0, 0.0]))
    node.receive_gradient(np.array([0.0, 1.0]))
    node.receive_gradient(np.array([np.nan, 1.0]))           # ignored
    for _ in range(5000):
        v = node.step(1e-3)
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-3)
    assert v[1] > 0.9                                        # turned toward +y
