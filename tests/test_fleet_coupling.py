"""Group teleoperation (services/fleet): the formation layer only dissipates, the group force is
(6) over the union of the vehicles' features and orthogonal to v_g, and Prop. 1 and Prop. 2
hold for the group coupling along sampled closed-loop trajectories (the tolerance of the
Prop. 1 check is the one derived in tests/test_propositions.py)."""

from __future__ import annotations

import numpy as np
import pytest

from activeteleop.services.common.coupling import DOF
from activeteleop.services.estimator import active
from activeteleop.services.fleet import formation
from activeteleop.services.fleet.formation import FormationConfig
from activeteleop.services.fleet.group_force import group_assistive_force, group_gradient
from activeteleop.services.fleet.session import FleetConfig, FleetSession
from activeteleop.services.master.device import DeviceParams
from activeteleop.services.operator.arm import ReleasedMaster
from activeteleop.services.runtime.session import SessionConfig
from activeteleop.services.uav_sim import world

PARAMS = DeviceParams()
DT = 1e-3
F_MAX = PARAMS.max_force
F_H_AMPLITUDE = np.array([0.3, 0.3, 0.3, 0.002, 0.002, 0.002])
ZOH_RATE = DT * PARAMS.rho * F_MAX * (F_MAX + float(np.hypot(*F_H_AMPLITUDE[:2]))) \
    / float(PARAMS.mass[0])
SLACK = 1e-7
CONFIG = FormationConfig()


def scattered(rng: np.random.Generator, n: int) -> np.ndarray:
    """Positions with some pairs inside the repulsion's separation."""
    p = rng.uniform(-20, 20, (n, 2))
    p[1] = p[0] + rng.uniform(-3, 3, 2)
    return p


def test_gradient_is_the_derivative_of_the_potential() -> None:
    rng = np.random.default_rng(0)
    offsets = formation.line_abreast(4, 24.0)
    p = scattered(rng, 4)
    g = formation.gradient(CONFIG, p, offsets)
    h = 1e-6
    numeric = np.zeros_like(p)
    for i in range(4):
        for k in range(2):
            dp = np.zeros_like(p)
            dp[i, k] = h
            numeric[i, k] = (formation.potential(CONFIG, p + dp, offsets)
                             - formation.potential(CONFIG, p - dp, offsets)) / (2 * h)
    np.testing.assert_allclose(g, numeric, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(g.sum(axis=0), 0.0, atol=1e-12)
    assert formation.potential(CONFIG, p, offsets) > 0
    assert formation.potential(CONFIG, offsets + [5.0, -3.0], offsets) == pytest.approx(0.0)


def test_group_velocity_does_no_work_on_the_formation() -> None:
    rng = np.random.default_rng(1)
    offsets = formation.line_abreast(3, 24.0)
    p = scattered(rng, 3)
    v0 = formation.potential(CONFIG, p, offsets)
    for shift in rng.normal(0, 50, (10, 2)):
        assert formation.potential(CONFIG, p + shift, offsets) == pytest.approx(v0, rel=1e-12)


@pytest.mark.parametrize("seed", [2, 3])
def test_sampled_layer_dissipates_for_any_group_velocity(seed: int) -> None:
    """v_i = v_g + u_i at 1 kHz with a random, jumping v_g: V never increases over a tick and
    the vehicles settle into the formation."""
    rng = np.random.default_rng(seed)
    n = 4
    offsets = formation.line_abreast(n, 24.0)
    p = scattered(rng, n)
    v_g = np.zeros(2)
    energy = [formation.potential(CONFIG, p, offsets)]
    for k in range(20_000):
        if k % 500 == 0:
            v_g = rng.normal(0, 2.0, 2)
        p = p + DT * formation.group_velocities(CONFIG, v_g, p, offsets)
        energy.append(formation.potential(CONFIG, p, offsets))
    increase = np.diff(energy)
    assert increase.max() <= 1e-12 * energy[0]
    # two vehicles that start on the wrong sides of each other go around (the repulsion), so
    # the settling is slow at first: measured V(20 s) / V(0) = 9e-4 and 5e-6 for seeds 2, 3
    assert energy[-1] < 1e-2 * energy[0]
    spread = p - p.mean(axis=0) - (offsets - offsets.mean(axis=0))
    assert np.abs(spread).max() < 2.0


def test_a_config_that_would_not_dissipate_is_refused() -> None:
    with pytest.raises(ValueError, match=r"dt n \(k \+ k_r\) / b"):
        FormationConfig(stiffness=400.0).check(3)
    with pytest.raises(ValueError, match="FormationConfig.damping"):
        FormationConfig(damping=0.0).check(3)
    with pytest.raises(ValueError, match="FormationConfig.separation_m"):
        FormationConfig(separation_m=float("nan")).check(3)
    FormationConfig().check(3)


def test_group_gradient_is_6_over_the_union_of_features() -> None:
    """sum_i (n_i / N) J_bar_i equals (6) summed feature by feature over every vehicle, each
    feature's J at its own vehicle's velocity, with the weights W = var / (ref N)."""
    rng = np.random.default_rng(4)
    counts = [5, 2, 9]
    velocities = rng.normal(0, 2, (3, 2))
    bearings = [_unit(rng.normal([0, 0, 1], 0.3, (n, 3))) for n in counts]
    variances = [rng.uniform(0.1, 1.0, n) for n in counts]
    per_vehicle = np.array([active.planar_gradient(s, v, w / n) for s, v, w, n
                            in zip(bearings, velocities, variances, counts, strict=True)])
    total = sum(counts)
    union = sum(active.planar_gradient(s[k:k + 1], v, w[k:k + 1] / total)
                for s, v, w in zip(bearings, velocities, variances, strict=True)
                for k in range(s.shape[0]))
    np.testing.assert_allclose(group_gradient(per_vehicle, np.array(counts)), union, rtol=1e-12)
    assert np.all(group_gradient(per_vehicle, np.zeros(3)) == 0)
    broken = per_vehicle.copy()
    broken[1] = np.nan
    assert np.all(np.isfinite(group_gradient(broken, np.array(counts))))


def test_group_force_is_orthogonal_to_the_group_velocity() -> None:
    rng = np.random.default_rng(5)
    for _ in range(100):
        v_g = rng.normal(0, 2, 2)
        f = group_assistive_force(rng.normal(size=(3, 2)), rng.integers(0, 20, 3), v_g, 3.0, 2.0)
        assert abs(f @ v_g) <= 1e-12 * max(1.0, np.linalg.norm(f) * np.linalg.norm(v_g))
        assert np.linalg.norm(f) <= 2.0 + 1e-12


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


class SinusoidOperator:
    """F_h (6,) per DOF the mean of 3 sinusoids (|F_h,i| <= F_H_AMPLITUDE_i), seeded."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.periods = rng.uniform(2.0, 20.0, (DOF, 3))
        self.phases = rng.uniform(0.0, 2 * np.pi, (DOF, 3))

    def force(self, t: float, x_m: np.ndarray, xd_m: np.ndarray, uav_xy: np.ndarray
              ) -> np.ndarray:
        return F_H_AMPLITUDE * np.sin(2 * np.pi * t / self.periods + self.phases).mean(axis=1)


def fleet(duration_s: float, operator, seed: int, x_m0: np.ndarray | None = None
          ) -> FleetSession:
    rng = np.random.default_rng([16, seed])
    features = world.jittered_grid(rng)
    offsets = formation.line_abreast(3, 24.0)
    start = offsets + rng.uniform(-6, 6, offsets.shape)
    config = FleetConfig(session=SessionConfig(duration_s=duration_s),
                         offsets=tuple(map(tuple, offsets)), start_xy=tuple(map(tuple, start)),
                         check_dissipation=True)
    session = FleetSession(config, features, operator, seed, x_m0=x_m0)
    session.run()
    return session


@pytest.mark.parametrize("seed", [0])
def test_proposition1_for_the_group_coupling(seed: int) -> None:
    """Three UAVs out of formation, the group force from their estimators: the master's
    coupling port does no work beyond the sampling tolerance, and the formation layer none."""
    session = fleet(8.0, SinusoidOperator(np.random.default_rng(seed)), seed)
    rec = session.record
    assert max(np.linalg.norm(f) for f in rec.f_a) > 0.05
    assert max(np.linalg.norm(v) for v in rec.v_g) > 0.2
    assert abs(session.master.energy.coupling) <= ZOH_RATE * 8.0 + SLACK
    assert session.orthogonality_violation <= 1e-9
    assert session.formation_violation <= 1e-12 * rec.formation_energy[0]
    assert rec.formation_energy[-1] < 0.05 * rec.formation_energy[0]


def test_proposition2_for_the_group_coupling() -> None:
    """F_h = 0 from a displaced master and a scattered formation: r_m -> 0, v_g -> 0 and every
    vehicle stops in formation."""
    x0 = np.array([0.03, -0.02, 0.01, 0.05, -0.05, 0.02])
    session = fleet(25.0, ReleasedMaster(), 2, x_m0=x0)
    rec = session.record
    assert np.linalg.norm(rec.v_g[1]) > 0.5
    # r_m decays with the device's M / D = 5 s: e^-5 = 0.7 % after 25 s
    assert np.linalg.norm(rec.v_g[-1]) < 0.02 * np.linalg.norm(rec.v_g[1])
    assert max(np.linalg.norm(u.velocity) for u in session.uavs) < 0.02
    assert rec.formation_energy[-1] < 1e-4 * rec.formation_energy[0]
