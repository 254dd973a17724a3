"""Every analytic Jacobian of the estimator against central finite differences.

Covers dynamics.state_jacobian, input_jacobian, rate_jacobian, measurement_jacobian,
cartesian_jacobian, state_from_cartesian_jacobian, and the excitation gradient (5) of the
excitation norm (3) (plus its weighted (6) and planar (12) forms).

Central differences with step h have truncation error O(h^2) and rounding error O(eps/h); with
h = 1e-6 (relative to the variable's magnitude) both are far below the tolerance used here,
atol = 1e-7 times the largest entry of the Jacobian, while a wrong sign or a missing term in any
entry changes it by far more than that.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import examples

from activeteleop.protocol import frames
from activeteleop.services.estimator import active, dynamics

STEP = 1e-6
REL_TOL = 1e-7
N_FEATURES = 8


def numerical_jacobian(f, x: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of a batched map f: (N, n) -> (N, m), shape (N, m, n).

    Each input column is perturbed for all features at once (the maps act row by row)."""
    x = np.asarray(x, dtype=float)
    n_in = x.shape[1]
    cols = []
    for j in range(n_in):
        h = STEP * np.maximum(1.0, np.abs(x[:, j]))
        xp = x.copy()
        xm = x.copy()
        xp[:, j] += h
        xm[:, j] -= h
        cols.append((f(xp) - f(xm)) / (2.0 * h[:, None]))
    return np.stack(cols, axis=-1)


def numerical_jacobian_single(f, y: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of f: (n,) -> (N, m) w.r.t. a vector shared by all features,
    shape (N, m, n)."""
    y = np.asarray(y, dtype=float)
    cols = []
    for j in range(y.shape[0]):
        h = STEP * max(1.0, abs(y[j]))
        yp = y.copy()
        ym = y.copy()
        yp[j] += h
        ym[j] -= h
        cols.append((f(yp) - f(ym)) / (2.0 * h))
    return np.stack(cols, axis=-1)


def assert_jacobian_close(J: np.ndarray, J_fd: np.ndarray) -> None:
    assert J.shape == J_fd.shape
    scale = max(1.0, float(np.abs(J_fd).max()))
    np.testing.assert_allclose(J, J_fd, rtol=0, atol=REL_TOL * scale)


def random_unit(rng: np.random.Generator, n: int) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def realistic_states(rng: np.random.Generator, n: int = N_FEATURES) -> np.ndarray:
    """(s, chi) of points 15-35 m away, below the downward camera (z_C > 0)."""
    s = random_unit(rng, n)
    s[:, 2] = np.abs(s[:, 2]) + 0.3
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    chi = 1.0 / rng.uniform(15.0, 35.0, n)
    return np.column_stack([s, chi])


def generic_states(rng: np.random.Generator, n: int = N_FEATURES) -> np.ndarray:
    """States off the unit sphere and with large chi: the formulas must hold for any x."""
    return np.column_stack([rng.normal(size=(n, 3)), rng.uniform(0.05, 2.0, n)])


STATE_KINDS = [realistic_states, generic_states]
TRIALS = pytest.mark.parametrize("trial", range(3))


@pytest.mark.parametrize("make_states", STATE_KINDS)
@pytest.mark.parametrize("dt", [1.0 / 30.0, 1.0])
@TRIALS
def test_state_jacobian(make_states, dt, trial):
    rng = np.random.default_rng([1, trial])
    x = make_states(rng)
    v = rng.normal(0.0, 1.5, 3)
    omega = rng.normal(0.0, 0.5, 3)
    J = dynamics.state_jacobian(x, v, omega, dt)
    J_fd = numerical_jacobian(lambda xx: dynamics.transition(xx, v, omega, dt), x)
    assert_jacobian_close(J, J_fd)


@pytest.mark.parametrize("make_states", STATE_KINDS)
@pytest.mark.parametrize("dt", [1.0 / 30.0, 1.0])
@TRIALS
def test_input_jacobian(make_states, dt, trial):
    rng = np.random.default_rng([2, trial])
    x = make_states(rng)
    v = rng.normal(0.0, 1.5, 3)
    omega = rng.normal(0.0, 0.5, 3)
    J = dynamics.input_jacobian(x, dt)
    J_fd = numerical_jacobian_single(lambda vv: dynamics.transition(x, vv, omega, dt), v)
    assert_jacobian_close(J, J_fd)


@pytest.mark.parametrize("make_states", STATE_KINDS)
@pytest.mark.parametrize("dt", [1.0 / 30.0, 1.0])
@TRIALS
def test_rate_jacobian(make_states, dt, trial):
    rng = np.random.default_rng([3, trial])
    x = make_states(rng)
    v = rng.normal(0.0, 1.5, 3)
    omega = rng.normal(0.0, 0.5, 3)
    J = dynamics.rate_jacobian(x, dt)
    J_fd = numerical_jacobian_single(lambda ww: dynamics.transition(x, v, ww, dt), omega)
    assert_jacobian_close(J, J_fd)


def test_measurement_jacobian():
    rng = np.random.default_rng(4)
    x = realistic_states(rng)
    J_fd = numerical_jacobian(dynamics.measurement, x)
    assert_jacobian_close(np.broadcast_to(dynamics.measurement_jacobian(), J_fd.shape), J_fd)


@pytest.mark.parametrize("make_states", STATE_KINDS)
@TRIALS
def test_cartesian_jacobian(make_states, trial):
    rng = np.random.default_rng([5, trial])
    x = make_states(rng)
    J = dynamics.cartesian_jacobian(x)
    J_fd = numerical_jacobian(dynamics.cartesian_from_state, x)
    assert_jacobian_close(J, J_fd)


@TRIALS
def test_state_from_cartesian_jacobian(trial):
    rng = np.random.default_rng([6, trial])
    # Camera-frame points 15-35 m away and below the camera, plus a few generic points.
    p = realistic_states(rng)
    p = p[:, :3] / p[:, 3:4]
    p = np.concatenate([p, rng.normal(0.0, 3.0, (4, 3))])
    J = dynamics.state_from_cartesian_jacobian(p)
    J_fd = numerical_jacobian(dynamics.state_from_cartesian, p)
    assert_jacobian_close(J, J_fd)


def test_cartesian_round_trip_and_chain_rule():
    """state_from_cartesian inverts cartesian_from_state on the unit sphere, and the product of
    the two Jacobians is the identity of R^3 (chain rule of the round trip P -> (s, chi) -> P)."""
    rng = np.random.default_rng(7)
    x = realistic_states(rng)
    p = dynamics.cartesian_from_state(x)
    np.testing.assert_allclose(dynamics.state_from_cartesian(p), x, rtol=0, atol=1e-13)
    chain = dynamics.cartesian_jacobian(x) @ dynamics.state_from_cartesian_jacobian(p)
    np.testing.assert_allclose(chain, np.broadcast_to(np.eye(3), chain.shape), rtol=0, atol=1e-12)


# ---- hypothesis: state and input Jacobians over a wide range of inputs -------------------------

finite = {"allow_nan": False, "allow_infinity": False}
vec3 = st.tuples(*[st.floats(-5.0, 5.0, **finite)] * 3).map(np.array)
direction = st.tuples(*[st.floats(-1.0, 1.0, **finite)] * 3).filter(
    lambda u: np.linalg.norm(u) > 0.1
)


@settings(max_examples=examples(200), deadline=None, database=None)
@given(
    bearings=st.lists(direction, min_size=1, max_size=6),
    chis=st.lists(st.floats(0.01, 1.0, **finite), min_size=6, max_size=6),
    v=vec3,
    omega=vec3,
    dt=st.floats(1e-3, 0.5, **finite),
)
def test_state_and_input_jacobians_hypothesis(bearings, chis, v, omega, dt):
    s = np.array(bearings, dtype=float)
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    x = np.column_stack([s, np.array(chis[: s.shape[0]])])
    assert_jacobian_close(
        dynamics.state_jacobian(x, v, omega, dt),
        numerical_jacobian(lambda xx: dynamics.transition(xx, v, omega, dt), x),
    )
    assert_jacobian_close(
        dynamics.input_jacobian(x, dt),
        numerical_jacobian_single(lambda vv: dynamics.transition(x, vv, omega, dt), v),
    )
    assert_jacobian_close(
        dynamics.rate_jacobian(x, dt),
        numerical_jacobian_single(lambda ww: dynamics.transition(x, v, ww, dt), omega),
    )


# ---- active estimation: the gradient (5) of the excitation norm (3) ----------------------------


@pytest.mark.parametrize("speed", [0.3, 1.5, 4.0])
@TRIALS
def test_excitation_gradient(speed, trial):
    rng = np.random.default_rng([8, trial])
    s = realistic_states(rng)[:, :3]
    v = speed * random_unit(rng, 1)[0]
    J = active.excitation_gradient(s, v)
    J_fd = numerical_jacobian_single(lambda vv: active.excitation_norm(s, vv)[:, None], v)
    assert_jacobian_close(J[:, None, :], J_fd)


def test_excitation_gradient_is_tangent_to_bearing():
    """J_v = 2 v^T (I - s s^T) is orthogonal to s and vanishes for v parallel to s."""
    rng = np.random.default_rng(9)
    s = realistic_states(rng)[:, :3]
    v = rng.normal(0.0, 1.5, 3)
    np.testing.assert_allclose(
        np.einsum("ni,ni->n", active.excitation_gradient(s, v), s), 0.0, atol=1e-13
    )
    for i in range(s.shape[0]):
        np.testing.assert_allclose(active.excitation_gradient(s[i : i + 1], 2.0 * s[i]), 0.0,
                                   atol=1e-13)


@pytest.mark.parametrize("n", [1, 2, 7])
def test_weighted_gradient(n):
    """Eq. (6) is the gradient of sum_i W_i ||Omega_i||, for one feature or many."""
    rng = np.random.default_rng(10)
    s = realistic_states(rng)[:n, :3]
    w = rng.uniform(0.5, 2.0, s.shape[0])
    v = rng.normal(0.0, 1.5, 3)
    J = active.weighted_gradient(s, v, w)
    J_fd = numerical_jacobian_single(
        lambda vv: np.atleast_2d(w @ active.excitation_norm(s, vv)), v
    )
    assert_jacobian_close(J[None, None, :], J_fd)
    assert np.linalg.norm(J) > 0


def test_weighted_gradient_of_no_feature_is_zero():
    J = active.weighted_gradient(np.zeros((0, 3)), np.array([1.0, -0.5, 0.0]), np.zeros(0))
    assert J.shape == (3,) and not J.any()


def test_planar_gradient():
    """Eq. (12): the gradient of sum_i W_i ||Omega_i|| w.r.t. the planar world velocity, where the
    camera-frame velocity is frames.planar_velocity_in_camera(v_plane)."""
    rng = np.random.default_rng(11)
    s = realistic_states(rng)[:, :3]
    w = rng.uniform(0.0, 2.0, s.shape[0])
    v_plane = rng.normal(0.0, 1.5, 2)

    def objective(vp):
        return np.atleast_2d(w @ active.excitation_norm(s, frames.planar_velocity_in_camera(vp)))

    J = active.planar_gradient(s, v_plane, w)
    J_fd = numerical_jacobian_single(objective, v_plane)
    assert_jacobian_close(J[None, None, :], J_fd)
