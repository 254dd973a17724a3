"""The master device (7) under the precompensation of [16] and its exact ZOH discretisation.

The reference is an independent numerical integration of the *original* device model (7),

    M xdd + D xd = F + tau(x, xd),    tau = precompensation_torque(x, xd)  (C = 0),

with the torque evaluated continuously inside the integrator (DOP853, rtol 1e-13), i.e. without
using the closed-loop matrices or the matrix exponential of device.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from support import examples

from activeteleop.services.master.device import (
    DOF,
    DeviceParams,
    MasterDevice,
    closed_loop_matrices,
    precompensated_r,
    precompensation_torque,
    storage,
)

DEFAULT = DeviceParams()
#: a second, deliberately different device: slow precompensation, unequal DOFs, rho lam != 1
SOFT = DeviceParams(
    mass=np.array([0.2, 0.3, 0.1, 1e-3, 2e-3, 5e-4]),
    damping=np.array([0.5, 0.1, 0.2, 1e-3, 1e-4, 2e-3]),
    rho=0.05,
    lam=20.0,
)
CASES = [(DEFAULT, 1e-3), (DEFAULT, 1.0 / 30.0), (SOFT, 1e-3), (SOFT, 0.05)]
CASE_IDS = ["default-1kHz", "default-30Hz", "soft-1kHz", "soft-20Hz"]

#: force scale per DOF: newtons on the translations, newton-metres on the rotations
FORCE_SCALE = np.array([1.0, 1.0, 1.0, 0.01, 0.01, 0.01])


def original_model_step(params: DeviceParams, y0: np.ndarray, force: np.ndarray, dt: float):
    """Integrate (7) with the precompensating torque over one step of constant external force."""
    m = np.asarray(params.mass, dtype=float)
    d = np.asarray(params.damping, dtype=float)

    def rhs(_t, y):
        x, xd = y[:DOF], y[DOF:]
        tau = precompensation_torque(params, x, xd)
        return np.concatenate([xd, (force + tau - d * xd) / m])

    sol = solve_ivp(rhs, (0.0, dt), y0, method="DOP853", rtol=1e-13, atol=1e-16)
    assert sol.success
    return sol.y[:, -1]


def random_device(params: DeviceParams, dt: float, rng: np.random.Generator) -> MasterDevice:
    dev = MasterDevice(params, dt, rng.uniform(-0.05, 0.05, DOF))
    dev.xd = rng.normal(size=DOF) * 0.1
    return dev


# ---- the local controller and (10) -----------------------------------------------------------


def test_precompensation_torque_is_minus_lambda_m_xd_plus_d_x():
    rng = np.random.default_rng(0)
    x, xd = rng.normal(size=DOF), rng.normal(size=DOF)
    for p in (DEFAULT, SOFT):
        expected = -p.lam * (p.mass * xd + p.damping * x)
        np.testing.assert_allclose(precompensation_torque(p, x, xd), expected, rtol=1e-15)


def test_r_m_definition_eq10():
    rng = np.random.default_rng(1)
    for p in (DEFAULT, SOFT):
        x, xd = rng.normal(size=DOF), rng.normal(size=DOF)
        r = precompensated_r(p, x, xd)
        np.testing.assert_allclose(r, p.rho * xd + p.lam * p.rho * x, rtol=1e-15)
        dev = MasterDevice(p, 1e-3, x)
        dev.xd = xd
        np.testing.assert_array_equal(dev.r, r)
    # with the paper's rho = 1/lambda, a device at rest has r_m = x_m (the gain K of Sec. IV)
    x = rng.normal(size=DOF)
    np.testing.assert_allclose(MasterDevice(DEFAULT, 1e-3, x).r, x, rtol=1e-15)


def test_storage_definition():
    r = np.array([0.01, -0.02, 0.003, 0.1, -0.2, 0.05])
    for p in (DEFAULT, SOFT):
        expected = sum(p.mass[i] * r[i] ** 2 for i in range(DOF)) / (2 * p.rho)
        assert storage(p, r) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("params", [DEFAULT, SOFT], ids=["default", "soft"])
def test_closed_loop_matrices_are_model_7_with_the_torque(params):
    """A (x, xd) + B F equals (xd, M^-1 (F + tau - D xd)) for random states and forces."""
    A, B = closed_loop_matrices(params)
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, xd, f = rng.normal(size=DOF), rng.normal(size=DOF), rng.normal(size=DOF)
        tau = precompensation_torque(params, x, xd)
        xdd = (f + tau - params.damping * xd) / params.mass
        for j in range(DOF):
            got = A[j] @ np.array([x[j], xd[j]]) + B[j] * f[j]
            np.testing.assert_allclose(got, [xd[j], xdd[j]], rtol=1e-12, atol=1e-12)


# ---- exact ZOH against the integrated original model ------------------------------------


@pytest.mark.parametrize(("params", "dt"), CASES, ids=CASE_IDS)
def test_zoh_single_step_matches_integrated_model(params, dt):
    rng = np.random.default_rng(3)
    for _ in range(10):
        dev = random_device(params, dt, rng)
        y0 = np.concatenate([dev.x, dev.xd])
        force = rng.normal(size=DOF) * FORCE_SCALE
        dev.step(force)
        y = original_model_step(params, y0, force, dt)
        np.testing.assert_allclose(dev.x, y[:DOF], rtol=0, atol=1e-12)
        np.testing.assert_allclose(dev.xd, y[DOF:], rtol=0, atol=1e-12)


@pytest.mark.parametrize(("params", "dt"), CASES, ids=CASE_IDS)
def test_zoh_many_steps_track_integrated_model(params, dt):
    """Two independent trajectories (device steps vs. integrator restarted from its own state)
    under a piecewise-constant force stay together over 40 steps."""
    rng = np.random.default_rng(4)
    dev = random_device(params, dt, rng)
    y = np.concatenate([dev.x, dev.xd])
    for _ in range(40):
        force = rng.normal(size=DOF) * FORCE_SCALE
        dev.step(force)
        y = original_model_step(params, y, force, dt)
        np.testing.assert_allclose(dev.x, y[:DOF], rtol=0, atol=1e-11)
        np.testing.assert_allclose(dev.xd, y[DOF:], rtol=0, atol=1e-11)


@settings(deadline=None, max_examples=examples(40))
@given(
    mass=st.floats(1e-4, 1.0),
    damping=st.floats(1e-5, 1.0),
    lam=st.floats(1.0, 2000.0),
    rho=st.floats(1e-4, 1.0),
    dt=st.sampled_from([1e-4, 1e-3, 1.0 / 30.0]),
    force=st.floats(-3.0, 3.0),
)
def test_zoh_single_dof_any_parameters(mass, damping, lam, rho, dt, force):
    params = DeviceParams(
        mass=np.full(DOF, mass), damping=np.full(DOF, damping), rho=rho, lam=lam
    )
    dev = MasterDevice(params, dt, np.full(DOF, 0.02))
    dev.xd = np.full(DOF, -0.05)
    y0 = np.concatenate([dev.x, dev.xd])
    f = np.full(DOF, force)
    dev.step(f)
    y = original_model_step(params, y0, f, dt)
    scale = 1.0 + np.abs(y).max()
    np.testing.assert_allclose(dev.x, y[:DOF], rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(dev.xd, y[DOF:], rtol=0, atol=1e-10 * scale)


def test_tolerance_separates_exact_from_naive_discretisation():
    """Control: forward Euler of the stiff closed loop (lambda dt = 1) misses the integrated
    model by orders of magnitude more than the 1e-12 tolerance used above."""
    A, B = closed_loop_matrices(DEFAULT)
    dt = 1e-3
    rng = np.random.default_rng(3)
    dev = random_device(DEFAULT, dt, rng)
    y0 = np.concatenate([dev.x, dev.xd])
    force = rng.normal(size=DOF) * FORCE_SCALE
    y = original_model_step(DEFAULT, y0, force, dt)
    state = np.stack([dev.x, dev.xd], axis=1)  # (6, 2)
    euler = state + dt * (np.einsum("jab,jb->ja", A, state) + B * force[:, None])
    assert np.abs(euler[:, 1] - y[DOF:]).max() > 1e-6
    dev.step(force)
    assert np.abs(dev.xd - y[DOF:]).max() < 1e-12


# ---- the precompensated closed loop M r' + D r = rho F -----------------------------------


@pytest.mark.parametrize("params", [DEFAULT, SOFT], ids=["default", "soft"])
def test_closed_loop_in_r_by_finite_differences(params):
    """Along a trajectory with a smooth force (piecewise constant at dt = 0.1 ms) and a random
    initial velocity (which excites the fast lambda mode in x and xd), the central difference
    of r satisfies M r' + D r = rho F; with the force switching at the ticks, the force acting
    across the two half-intervals around tick k is (F_{k-1} + F_k) / 2. Residual O(dt^2):
    measured <= 1.1e-7 of the force scale, tolerance 1e-6; a 1 % error in D gives >= 1e-4."""
    dt = 1e-4
    rng = np.random.default_rng(5)
    dev = random_device(params, dt, rng)
    dev.xd = rng.normal(size=DOF)  # large initial velocity: strong fast transient in x, xd
    freq = rng.uniform(0.5, 5.0, DOF)
    phase = rng.uniform(0, 2 * np.pi, DOF)
    n = 3000
    forces = np.array([FORCE_SCALE * np.sin(2 * np.pi * freq * k * dt + phase) for k in range(n)])
    r = [dev.r]
    xd = [dev.xd.copy()]
    for k in range(n):
        dev.step(forces[k])
        r.append(dev.r)
        xd.append(dev.xd.copy())
    r, xd = np.array(r), np.array(xd)
    r_dot = (r[2:] - r[:-2]) / (2 * dt)
    f_mid = 0.5 * (forces[:-1] + forces[1:])
    lhs = params.mass * r_dot + params.damping * r[1:-1]
    rhs = params.rho * f_mid
    scale = np.abs(rhs).max(axis=0) + np.abs(params.damping * r).max(axis=0)
    assert np.all(np.abs(lhs - rhs).max(axis=0) <= 1e-6 * scale)
    # not vacuous: xd relaxes on the fast time scale 1/lambda, which r does not show
    k_fast = int(round(3.0 / (params.lam * dt)))
    assert np.abs(xd[k_fast] - xd[0]).max() > 0.5 * np.abs(xd[0]).max()


@pytest.mark.parametrize(("params", "dt"), CASES, ids=CASE_IDS)
def test_r_under_constant_force_is_first_order_exponential(params, dt):
    """Solution of M r' + D r = rho F: r(t) = r_inf + (r0 - r_inf) exp(-D t / M)."""
    rng = np.random.default_rng(6)
    dev = random_device(params, dt, rng)
    force = rng.normal(size=DOF) * FORCE_SCALE
    r0 = dev.r
    r_inf = params.rho * force / params.damping
    for k in range(1, 201):
        dev.step(force)
        t = k * dt
        expected = r_inf + (r0 - r_inf) * np.exp(-params.damping * t / params.mass)
        np.testing.assert_allclose(dev.r, expected, rtol=1e-9, atol=1e-12)


def test_storage_rate_is_port_power_minus_dissipation():
    """H_m' = F^T r - r^T D r / rho, by a central difference along a trajectory."""
    dt = 1e-4
    rng = np.random.default_rng(8)
    dev = random_device(DEFAULT, dt, rng)
    force = rng.normal(size=DOF) * FORCE_SCALE
    h = [storage(DEFAULT, dev.r)]
    r = [dev.r]
    for _ in range(400):
        dev.step(force)
        h.append(storage(DEFAULT, dev.r))
        r.append(dev.r)
    h, r = np.array(h), np.array(r)
    h_dot = (h[2:] - h[:-2]) / (2 * dt)
    mid = r[1:-1]
    expected = mid @ force - np.einsum("ki,i,ki->k", mid, DEFAULT.damping, mid) / DEFAULT.rho
    np.testing.assert_allclose(h_dot, expected, rtol=1e-6, atol=1e-9)


def integrated_dissipation(params: DeviceParams, y0: np.ndarray, force: np.ndarray, dt: float):
    """The integral of r^T D r / rho over one step of (7) with the torque, by DOP853 on the
    original model with the integral as an extra state."""
    m, d = np.asarray(params.mass), np.asarray(params.damping)

    def rhs(_t, y):
        x, xd = y[:DOF], y[DOF:2 * DOF]
        r = precompensated_r(params, x, xd)
        tau = precompensation_torque(params, x, xd)
        return np.concatenate([xd, (force + tau - d * xd) / m, [r @ (d * r) / params.rho]])

    sol = solve_ivp(rhs, (0.0, dt), np.concatenate([y0, [0.0]]), method="DOP853",
                    rtol=1e-13, atol=1e-20)
    assert sol.success
    return sol.y[-1, -1]


@pytest.mark.parametrize("params,dt", CASES, ids=CASE_IDS)
def test_dissipation_is_the_integral_of_r_d_r_over_the_step(params, dt):
    """MasterDevice.dissipation against the integrated model, with and without a force, and
    against the energy balance H_m(0) - H_m(dt) = dissipation when no force acts."""
    rng = np.random.default_rng(11)
    for force_scale in (0.0, 1.0, 30.0):
        dev = random_device(params, dt, rng)
        force = rng.normal(size=DOF) * FORCE_SCALE * force_scale
        y0 = np.concatenate([dev.x, dev.xd])
        expected = integrated_dissipation(params, y0, force, dt)
        assert dev.dissipation(force) == pytest.approx(expected, rel=1e-9)
        if force_scale == 0.0:
            h0 = storage(params, dev.r)
            got = dev.dissipation(force)
            dev.step(force)
            assert got == pytest.approx(h0 - storage(params, dev.r), rel=1e-9)


@pytest.mark.parametrize("params,dt", CASES, ids=CASE_IDS)
def test_a_step_is_the_free_response_plus_r_per_force_times_the_force(params, dt):
    """What the tank's exact limit rests on (node._tank_scale): r after a step with force F is
    r_free() + r_per_force * F, DOF by DOF."""
    rng = np.random.default_rng(12)
    dev = random_device(params, dt, rng)
    force = rng.normal(size=DOF) * FORCE_SCALE
    predicted = dev.r_free() + dev.r_per_force * force
    y = original_model_step(params, np.concatenate([dev.x, dev.xd]), force, dt)
    dev.step(force)
    np.testing.assert_allclose(dev.r, predicted, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(dev.r, precompensated_r(params, y[:DOF], y[DOF:]),
                               rtol=1e-9, atol=1e-13)


# ---- DeviceParams validation --------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"rho": 0.0},
        {"rho": -1e-3},
        {"lam": 0.0},
        {"lam": -1000.0},
        {"mass": np.array([0.05, 0.05, 0.0, 1e-4, 1e-4, 1e-4])},
        {"mass": np.array([0.05, -0.05, 0.05, 1e-4, 1e-4, 1e-4])},
        {"damping": np.zeros(DOF)},
        {"damping": np.array([0.01, 0.01, 0.01, 2e-5, -2e-5, 2e-5])},
    ],
    ids=["rho0", "rho<0", "lam0", "lam<0", "mass0", "mass<0", "damping0", "damping<0"],
)
def test_device_params_rejects_invalid(kwargs):
    (name,) = kwargs
    with pytest.raises(ValueError, match=f"^DeviceParams.{name} must "):
        DeviceParams(**kwargs)


def test_device_params_defaults_are_valid_and_paper_values():
    p = DeviceParams()
    assert p.rho == pytest.approx(1e-3)
    assert p.rho * p.lam == pytest.approx(1.0)
    assert np.all(p.mass > 0) and np.all(p.damping > 0)
    assert p.mass.shape == (DOF,) and p.damping.shape == (DOF,)
    # the r_m time constant M / D of the translations is the 5 s quoted in the docs
    np.testing.assert_allclose(p.mass[:3] / p.damping[:3], 5.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"rho": float("nan")},
        {"lam": float("nan")},
        {"lam": float("inf")},
        {"mass": np.array([0.05, np.nan, 0.05, 1e-4, 1e-4, 1e-4])},
        {"damping": np.full(DOF, np.nan)},
        {"mass": np.full(3, 0.05)},
        {"max_force": -3.3},
        {"max_force": float("nan")},
        {"workspace": -0.08},
    ],
    ids=["rho-nan", "lam-nan", "lam-inf", "mass-nan", "damping-nan", "mass-shape",
         "max_force<0", "max_force-nan", "workspace<0"],
)
def test_device_params_rejects_non_finite_and_unchecked_fields(kwargs):
    (name,) = kwargs
    with pytest.raises(ValueError, match=f"^DeviceParams.{name} must "):
        DeviceParams(**kwargs)


def test_device_params_errors_say_what_is_wrong():
    with pytest.raises(ValueError, match=r"^DeviceParams.rho must be finite and > 0, got 0.0$"):
        DeviceParams(rho=0.0)
    with pytest.raises(ValueError, match=r"^DeviceParams.mass must hold 6 diagonal entries, "
                                         r"got shape \(3,\)$"):
        DeviceParams(mass=np.ones(3))
    with pytest.raises(ValueError, match=r"^DeviceParams.damping must be finite and > 0 "
                                         r"\(positive definite diagonal\), got \["):
        DeviceParams(damping=np.zeros(DOF))
