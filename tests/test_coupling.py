"""The master-slave coupling (11)-(13): v_s = kappa Q r_m, the assistive force F_a (12) and
F_m = Q^T F_a.

The property behind Proposition 1 is F_a^T Q r_m = 0 (F_a orthogonal to the commanded slave
velocity), hence F_m^T r_m = 0: the coupling does no work on the master. These tests check it to
floating-point precision with hypothesis over wide input ranges.

Floating-point bound used throughout: F_a = c P j with the scalar c = gain * s, s <= 1 the clamp
factor, and P = I - v v^T / v^T v computed in floating point. Every entry of the computed P, the
mat-vec P j, the scaling and the final dot product with v each contribute a relative error of a
few eps, so |F_a . v| <= K eps |gain| |j| |v| with K = 16 (a generous constant; the measured
values are below 2 eps |gain||j||v|). An unprojected force violates this by many orders of
magnitude unless j is (numerically) parallel to v.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from support import examples

from activeteleop.services.common import coupling
from activeteleop.services.common.coupling import DOF
from activeteleop.services.master.node import MasterConfig, MasterNode

EPS = np.finfo(float).eps
K_ORTH = 16.0

SETTINGS = settings(deadline=None, max_examples=examples(400))


def signed_magnitude(min_exp: int, max_exp: int) -> st.SearchStrategy[float]:
    """Floats +-m * 10^e with m in [0.1, 1] and e in [min_exp, max_exp], plus exact zero."""
    scaled = st.builds(
        lambda sign, m, e: sign * m * 10.0**e,
        st.sampled_from([-1.0, 1.0]),
        st.floats(0.1, 1.0),
        st.integers(min_exp, max_exp),
    )
    return st.one_of(st.just(0.0), scaled)


def vec(n: int, min_exp: int = -30, max_exp: int = 6) -> st.SearchStrategy[np.ndarray]:
    return st.lists(signed_magnitude(min_exp, max_exp), min_size=n, max_size=n).map(np.array)


positive = st.builds(lambda m, e: m * 10.0**e, st.floats(0.1, 1.0), st.integers(-3, 3))
gains = st.builds(lambda s, g: s * g, st.sampled_from([-1.0, 1.0]), positive)
kappas = positive


def assert_orthogonal(f: np.ndarray, v: np.ndarray, scale: float) -> None:
    """|f . v| <= K eps scale |v| where scale bounds |gain| |j| (see the module docstring)."""
    speed = math.hypot(*v)
    dot = abs(float(f @ v))
    assert dot <= K_ORTH * EPS * scale * speed


def independent_projection(j: np.ndarray, v: np.ndarray) -> np.ndarray:
    """j minus its component along v, computed with the unit vector (a different formula)."""
    u = v / np.linalg.norm(v)
    return j - u * (u @ j)


# ---- F_a^T v_s = 0 and F_m^T r_m = 0 --------------------------------------------------------


@SETTINGS
@given(j=vec(2), r_m=vec(DOF), kappa=kappas, gain=gains, limit=positive)
def test_assistive_force_is_orthogonal_to_slave_velocity(j, r_m, kappa, gain, limit):
    v_s = coupling.slave_velocity(r_m, kappa)
    f_a = coupling.assistive_force(j, v_s, gain, limit)
    assert f_a.shape == (2,)
    assert np.all(np.isfinite(f_a))
    assert_orthogonal(f_a, v_s, abs(gain) * float(np.linalg.norm(j)))


@SETTINGS
@given(j=vec(2), r_m=vec(DOF), kappa=kappas, gain=gains, limit=positive)
def test_master_force_does_no_work_on_r_m(j, r_m, kappa, gain, limit):
    """F_m = Q^T F_a (13) acts on the first two DOFs only and F_m^T r_m = F_a^T Q r_m = 0."""
    v_s = coupling.slave_velocity(r_m, kappa)
    f_a = coupling.assistive_force(j, v_s, gain, limit)
    f_m = coupling.master_force(f_a)
    assert f_m.shape == (DOF,)
    np.testing.assert_array_equal(f_m[:2], f_a)
    np.testing.assert_array_equal(f_m[2:], 0.0)
    # F_m^T r_m = F_a^T (Q r_m) = F_a^T v_s / kappa (up to one rounding per component of v_s)
    work = abs(float(f_m @ r_m))
    q_r = math.hypot(*r_m[:2])
    assert work <= K_ORTH * EPS * abs(gain) * math.hypot(*j) * q_r


@SETTINGS
@given(r_m=vec(DOF), kappa=kappas)
def test_slave_velocity_is_kappa_q_r(r_m, kappa):
    """v_s = kappa Q r_m with Q = [I2 0] (11)."""
    np.testing.assert_array_equal(coupling.slave_velocity(r_m, kappa), kappa * r_m[:2])
    np.testing.assert_array_equal(coupling.Q, np.hstack([np.eye(2), np.zeros((2, DOF - 2))]))


@SETTINGS
@given(j=vec(2), gain=gains, limit=positive)
def test_zero_slave_velocity_leaves_force_unprojected(j, gain, limit):
    """At v_s = 0 the projector of (12) is undefined: the force is k J_bar_v, clamped."""
    f_a = coupling.assistive_force(j, np.zeros(2), gain, limit)
    expected = gain * j
    norm = float(np.linalg.norm(expected))
    if norm > limit:
        expected = expected * (limit / norm)
    np.testing.assert_allclose(f_a, expected, rtol=4 * EPS, atol=0.0)
    assert float(f_a @ np.zeros(2)) == 0.0


@pytest.mark.parametrize("speed", [1e-9 * 1.0001, 1e-6, 1e-3, 1.0, 1e3, 1e6])
def test_orthogonal_at_tiny_and_large_speeds(speed):
    rng = np.random.default_rng(7)
    for _ in range(200):
        direction = rng.normal(size=2)
        v_s = speed * direction / np.linalg.norm(direction)
        j = rng.normal(size=2) * 10.0 ** rng.uniform(-6, 6)
        f_a = coupling.assistive_force(j, v_s, 3.0, 3.3)
        # the force is really there (j is not parallel to v_s for random draws) ...
        assert np.linalg.norm(f_a) > 0.0
        # ... and its cosine with v_s is at rounding level
        cos = abs(f_a @ v_s) / (np.linalg.norm(f_a) * speed)
        assert cos < 1e-12


@pytest.mark.parametrize("speed", [5e-10, 1e-12, 1e-100])
def test_orthogonal_at_vanishing_speeds(speed):
    """The projector of (12) is applied for any v_s with a representable v_s.v_s."""
    v_s = np.array([speed, 0.0])
    f_a = coupling.assistive_force(np.array([1.0, 1.0]), v_s, 1.0, 10.0)
    assert np.linalg.norm(f_a) > 0.0
    assert abs(f_a @ v_s) <= K_ORTH * EPS * np.linalg.norm(f_a) * speed


def test_zero_speed_leaves_the_gradient_unprojected():
    """At v_s = 0 the projector is undefined; the force is k J_bar (and F_a^T v_s = 0)."""
    j = np.array([1.0, 1.0])
    np.testing.assert_array_equal(coupling.assistive_force(j, np.zeros(2), 1.0, 10.0), j)


# ---- the clamp --------------------------------------------------------------------------


@SETTINGS
@given(j=vec(2), r_m=vec(DOF), kappa=kappas, gain=gains, limit=positive)
def test_clamp_bounds_norm_and_keeps_direction(j, r_m, kappa, gain, limit):
    v_s = coupling.slave_velocity(r_m, kappa)
    f_a = coupling.assistive_force(j, v_s, gain, limit)
    norm = float(np.linalg.norm(f_a))
    assert norm <= limit * (1.0 + 4 * EPS)

    p = independent_projection(j, v_s) if np.any(v_s) else j
    p_norm = float(np.linalg.norm(p))
    # away from j (numerically) parallel to v_s the projection is well conditioned
    assume(p_norm > 1e-6 * float(np.linalg.norm(j)) and p_norm > 0.0)
    unclamped = gain * p
    expected_norm = min(abs(gain) * p_norm, limit)
    np.testing.assert_allclose(norm, expected_norm, rtol=1e-8)
    # same direction (including the sign of the gain): unit vectors agree
    np.testing.assert_allclose(f_a / norm, unclamped / np.linalg.norm(unclamped), atol=1e-8)


@SETTINGS
@given(f=vec(2, -30, 9), limit=positive)
def test_clamp_norm_scales_only(f, limit):
    out = coupling.clamp_norm(f, limit)
    norm = float(np.linalg.norm(f))
    if norm <= limit:
        np.testing.assert_array_equal(out, f)
    else:
        assert np.linalg.norm(out) == pytest.approx(limit, rel=4 * EPS)
        np.testing.assert_allclose(out * (norm / limit), f, rtol=8 * EPS, atol=0.0)


# ---- non-finite inputs --------------------------------------------------------------------

NON_FINITE = [np.nan, np.inf, -np.inf]


@pytest.mark.parametrize("bad", NON_FINITE)
@pytest.mark.parametrize("where", ["j_bar", "v_s", "r_m", "gain"])
def test_non_finite_input_gives_zero_force(bad, where):
    j = np.array([0.7, -1.3])
    r_m = np.array([0.01, 0.02, 0.0, 0.0, 0.0, 0.0])
    gain = 3.0
    if where == "j_bar":
        j = j.copy()
        j[1] = bad
    elif where == "r_m":
        r_m = r_m.copy()
        r_m[0] = bad
    elif where == "gain":
        gain = bad
    with np.errstate(all="ignore"):
        v_s = coupling.slave_velocity(r_m, 50.0)
        if where == "v_s":
            v_s = np.array([bad, 0.3])
        f_a = coupling.assistive_force(j, v_s, gain, 3.3)
    np.testing.assert_array_equal(f_a, np.zeros(2))


@pytest.mark.parametrize("bad", NON_FINITE)
def test_clamp_norm_non_finite_is_zero(bad):
    out = coupling.clamp_norm(np.array([bad, 1.0]), 3.3)
    assert out.shape == (2,) and out.dtype == np.float64
    np.testing.assert_array_equal(out, np.zeros(2))


def test_a_zero_limit_clamps_every_force_to_zero():
    """limit 0 is allowed (a device told to render no force)."""
    out = coupling.clamp_norm(np.array([3.0, -4.0]), 0.0)
    np.testing.assert_array_equal(out, np.zeros(2))


@pytest.mark.parametrize("limit", [np.nan, -1.0, np.inf])
def test_invalid_limit_is_rejected(limit):
    """A NaN limit would silently disable the clamp and a negative one would flip the force."""
    with pytest.raises(ValueError, match="limit"):
        coupling.assistive_force(np.array([1.0, 2.0]), np.array([1.0, 0.0]), 1.0, limit)


# ---- MasterNode with reproject=True: orthogonal at every tick ------------------------------

@settings(deadline=None, max_examples=examples(60))
@given(
    x0=st.lists(signed_magnitude(-14, -1), min_size=2, max_size=2),
    force_exp=st.integers(-6, 1),
    period=st.integers(1, 50),
    f_h_scale=st.sampled_from([0.0, 1e-9, 0.1, 2.0]),
    seed=st.integers(0, 2**32 - 1),
)
def test_master_node_reprojected_force_is_orthogonal_every_tick(
    x0, force_exp, period, f_h_scale, seed
):
    """200 ticks; a new F_a (random direction, magnitude ~10^force_exp N, possibly above the
    device's max_force) arrives every `period` ticks, the operator pushes with a random F_h."""
    rng = np.random.default_rng(seed)
    node = MasterNode(MasterConfig(reproject=True), np.array(list(x0) + [0.0] * 4))
    t = 0.0
    held = np.zeros(2)
    for k in range(200):
        if k % period == 0:
            f_a = rng.normal(size=2) * 10.0**force_exp
            node.receive_force(f_a, t)
            held = coupling.clamp_norm(f_a, node.config.device.max_force)
        f_m = node.coupling_force(t)
        v_s = node.slave_velocity()
        assert not f_m[2:].any()
        assert_orthogonal(f_m[:2], v_s, math.hypot(*held))
        # not vacuous: the applied force is the held one minus its v_s component
        expected = independent_projection(held, v_s) if np.any(v_s) else held
        assert np.abs(f_m[:2] - expected).max() <= 1e-12 * 10.0**force_exp
        out = node.step(t, f_h_scale * rng.normal(size=DOF))
        assert np.array_equal(out.f_m, f_m)
        t += node.dt


def test_master_node_without_reprojection_holds_stale_force():
    """Control for the test above: with reproject=False the held F_a is applied as received and
    is no longer orthogonal once v_s has turned, so the orthogonality check can fail."""
    x0 = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    node = MasterNode(MasterConfig(reproject=False), x0)
    # F_a orthogonal to the current v_s = (1, 0) m/s ...
    node.receive_force(np.array([0.0, 3.0]), 0.0)
    t = 0.0
    for _ in range(30):
        node.step(t, np.zeros(DOF))
        t += node.dt
    f_m = node.coupling_force(t)
    v_s = node.slave_velocity()
    np.testing.assert_array_equal(f_m[:2], [0.0, 3.0])
    # ... but after 30 ms v_s has turned toward the force and they are no longer orthogonal
    assert f_m[:2] @ v_s > 1e3 * K_ORTH * EPS * 3.0 * np.linalg.norm(v_s)
