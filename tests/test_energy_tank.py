"""Issue 6: the impaired link, the master-side energy tank, and what they do in closed loop."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from support import examples

from activeteleop.services.master.node import MasterConfig, MasterNode
from activeteleop.services.master.tank import EnergyTank, TankConfig, max_scale
from activeteleop.services.operator.arm import ArmParams, HumanArm, ReleasedMaster, WanderIntention
from activeteleop.services.runtime.link import ImpairedLink, LinkConfig, round_trip
from activeteleop.services.runtime.session import TeleopSession
from activeteleop.services.uav_sim import world
from activeteleop.tools.experiments import delay, fig4

DELAYS_MS = (0, 50, 200, 500, 1000)


# ---- the link ---------------------------------------------------------------------------------

def test_link_delay_loss_and_fifo_order():
    link = ImpairedLink(LinkConfig(delay_s=0.1, jitter_s=0.05, loss=0.2),
                        np.random.default_rng(0))
    for k in range(2000):
        link.send(k * 0.001, k)
    got, times = [], []
    for k in range(3000):
        t = k * 0.001
        for item in link.receive(t):
            got.append(item)
            times.append(t - item * 0.001)
    assert got == sorted(got)                               # FIFO: never reordered
    assert min(times) >= 0.1 - 1e-9 and max(times) <= 0.15 + 0.05
    assert link.lost == 2000 - len(got) and 0.15 < link.lost / 2000 < 0.25
    assert link.in_flight == 0


def test_link_reorders_only_when_asked_and_is_seeded():
    def run(reorder, seed):
        link = ImpairedLink(LinkConfig(0.01, 0.05, reorder=reorder), np.random.default_rng(seed))
        for k in range(500):
            link.send(k * 0.001, k)
        return link.receive(10.0)
    assert run(True, 1) != sorted(run(True, 1)) and run(True, 1) == run(True, 1)
    assert run(False, 1) == list(range(500))
    with pytest.raises(ValueError, match="loss"):
        LinkConfig(loss=1.0)
    assert round_trip(0.2, 0.04, 0.05) == LinkConfig(0.1, 0.02, 0.05)


# ---- the tank, alone --------------------------------------------------------------------------

def magnitudes(low: float, high: float):
    """Floats spread over every decade between 10^low and 10^high, and 0."""
    return st.one_of(st.just(0.0), st.integers(low, high).flatmap(
        lambda e: st.floats(10.0**e, 10.0**(e + 1))))


@example(a=1.0, b=1e-17, budget=0.5)          # (-a + sqrt(a^2 + 4 b budget)) / 2b cancels to 0
@example(a=0.0, b=0.125, budget=5e-324)       # a^2 + 4 b budget underflows
@example(a=-0.5, b=1.0, budget=0.0)           # extraction first: alpha up to -a / b
@example(a=0.0, b=1.0, budget=0.0)            # an empty budget and no linear term: 0
@given(a=st.one_of(magnitudes(-20, 0), magnitudes(-20, 0).map(lambda x: -x)),
       b=magnitudes(-20, 0), budget=magnitudes(-20, 0))
def test_max_scale_is_the_largest_admissible_scale(a, b, budget):
    alpha = max_scale(a, b, budget)
    assert 0.0 <= alpha <= 1.0
    scale = abs(a) + b + budget                     # rounding of dE(alpha) is relative to this
    assert a * alpha + b * alpha**2 <= budget + 1e-15 * scale
    if alpha < 1.0:   # a little more would exceed the budget
        more = min(1.0, alpha * (1 + 1e-9) + 1e-300)
        assert a * more + b * more**2 > budget - 1e-15 * scale


@settings(max_examples=examples(50), deadline=None)
@given(st.lists(st.tuples(st.floats(-1e-3, 1e-3), st.floats(0.0, 1e-3)), max_size=200))
def test_tank_bookkeeping(steps):
    tank = EnergyTank(TankConfig(initial=2e-3, maximum=4e-3, floor=1e-4))
    for delta_e, dissipated in steps:
        tank.update(delta_e, dissipated)
        assert tank.level <= 4e-3 + 1e-15
        assert tank.level == pytest.approx(tank.available - tank.delivered - tank.discarded,
                                           abs=1e-12)


def _tank(level: float, floor: float = 1e-4, ramp: float = 5e-4, harvest: float = 1.0):
    tank = EnergyTank(TankConfig(initial=level, maximum=1.0, floor=floor, ramp=ramp,
                                 harvest=harvest))
    assert tank.level == level
    return tank


@example(budget=0.0078125, a=0.0078125, b=0.0)    # floor + budget - floor rounds below budget
@example(budget=2e-05, a=1e-05, b=1e-05)         # and then the root rounds to 1
@given(budget=st.floats(1e-9, 1e-2), a=st.floats(1e-9, 1e-1), b=st.floats(0.0, 1e-1))
def test_above_the_ramp_an_injecting_tick_takes_the_tank_exactly_to_its_floor(budget, a, b):
    """alpha_max: a tick that would deliver more than the tank holds above its floor is scaled
    so that it delivers exactly that (the tank then sits on its floor), and no less."""
    floor = 1e-4
    tank = _tank(floor + budget, floor=floor, ramp=budget / 2)     # ramp factor 1
    budget = tank.level - floor                                     # as rounded in the tank
    alpha = tank.scale(a, b)
    delivered = a * alpha + b * alpha**2
    if a + b <= budget:
        assert alpha == 1.0
    else:                              # the root may round to 1 when a + b exceeds by an ulp
        assert 0.0 < alpha <= 1.0
        assert delivered == pytest.approx(budget, rel=1e-12)
    tank.update(delivered, 0.0)
    assert tank.level >= floor - 1e-15 * (a + b)


def test_the_ramp_fades_an_injecting_force_near_the_floor():
    """alpha_ramp = (T - floor) / ramp when the tick would inject, whatever it would inject:
    half the ramp above the floor, half the force, even for a tick that injects almost nothing
    and has no quadratic term."""
    for a, b in ((1e-12, 0.0), (1e-12, 1e-12), (0.0, 1e-12)):
        tank = _tank(1e-4 + 2.5e-4)
        assert tank.scale(a, b) == pytest.approx(0.5, rel=1e-12)
        assert tank.last_scale == tank.scale(a, b)
    assert _tank(1e-4 + 5e-4).scale(1e-12, 0.0) == 1.0           # at the top of the ramp
    assert _tank(1e-4).scale(1e-12, 0.0) == 0.0                  # on the floor


@pytest.mark.parametrize("level", [1e-4, 2e-4, 1e-2])
def test_extraction_is_never_scaled(level):
    """A tick whose coupling takes energy out of the master (dE(1) <= 0) is never scaled, not
    even from an empty tank; the energy it extracts is stored."""
    tank = _tank(level)
    for a, b in ((-1e-3, 0.0), (-1e-3, 5e-4), (0.0, 0.0)):
        assert tank.scale(a, b) == 1.0
    tank.update(-1e-3, 0.0)
    assert tank.level == pytest.approx(level + 1e-3)


@pytest.mark.parametrize("harvest", [1.0, 0.5, 0.0])
def test_the_tank_harvests_its_share_of_the_damping(harvest):
    tank = _tank(2e-3, harvest=harvest)
    tank.update(0.0, 4e-4)
    assert tank.level == pytest.approx(2e-3 + harvest * 4e-4, rel=1e-12)
    assert tank.harvested == pytest.approx(harvest * 4e-4, rel=1e-12)
    tank.update(0.0, -1.0)                     # a negative "dissipation" is no energy
    assert tank.level == pytest.approx(2e-3 + harvest * 4e-4, rel=1e-12)


def test_the_default_tank_harvests_all_of_the_damping():
    tank = EnergyTank(TankConfig())
    tank.update(0.0, 1e-4)
    assert tank.level == pytest.approx(TankConfig().initial + 1e-4)


def test_energy_above_the_maximum_is_discarded_and_counted():
    tank = EnergyTank(TankConfig(initial=3e-3, maximum=4e-3))
    tank.update(-2e-3, 0.0)
    assert tank.level == 4e-3 and tank.discarded == pytest.approx(1e-3)


def test_a_released_master_harvests_what_its_damping_dissipated():
    """No force at all: the master's storage H_m drains through its damping, and the tank takes
    in exactly that dissipation, never more (the squared trapezoid of r counted 3e-9 too much)."""
    cfg = MasterConfig(tank=TankConfig(initial=0.0, maximum=1.0, floor=0.0))
    node = MasterNode(cfg, x0=np.array([0.02, -0.01, 0.015, 0.1, 0.0, -0.1]))
    h0 = node.storage()
    for k in range(3000):
        node.step(k * 1e-3, np.zeros(6))
    drained = h0 - node.storage()
    assert drained > 0.5 * h0                  # M / D = 5 s: most of it in 3 s
    assert node.tank.harvested == pytest.approx(drained, rel=1e-9)
    assert node.tank.harvested <= drained * (1 + 1e-12)
    assert node.tank.level == pytest.approx(node.tank.harvested)


@settings(max_examples=examples(60), deadline=None)
@given(x0=st.lists(st.floats(-0.05, 0.05), min_size=6, max_size=6),
       f_a=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
       f_h=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
       budget=st.floats(1e-11, 1e-4))
def test_the_masters_tank_limit_is_exact_for_its_device(x0, f_a, f_h, budget):
    """The master's per-tick prediction dE(alpha) = a alpha + b alpha^2 is the ZOH device's
    exact response (r_after = r_free + r_per_force (f_h + alpha f_m)): a limited tick ends on
    the floor, never below it, and an unlimited one leaves the tank what it did not deliver.
    The ramp (1e-12) is below every budget, so only alpha_max limits."""
    floor = 1e-4
    cfg = MasterConfig(reproject=False, tank=TankConfig(initial=floor + budget, maximum=1.0,
                                                        floor=floor, ramp=1e-12, harvest=0.0))
    node = MasterNode(cfg, x0=np.array(x0))
    node.device.xd = np.array(x0[::-1]) * 10.0
    node.receive_force(np.array(f_a), 0.0)
    node.step(0.0, np.array(f_h))
    tank = node.tank
    assert tank.level >= floor - 1e-13
    if 0.0 < tank.last_scale < 1.0:
        assert tank.level == pytest.approx(floor, abs=1e-13)
    assert tank.level == pytest.approx(floor + budget - tank.delivered, abs=1e-15)


@pytest.mark.parametrize("kwargs,field", [
    ({"initial": 1.0, "maximum": 0.5}, "the tank needs 0 <= floor <= initial <= maximum"),
    ({"floor": 3e-3, "initial": 2e-3}, "the tank needs 0 <= floor <= initial <= maximum"),
    ({"floor": -1e-4}, "the tank needs 0 <= floor <= initial <= maximum"),
    ({"ramp": 0.0}, "ramp must be > 0"),
    ({"ramp": -1.0}, "ramp must be > 0"),
    ({"harvest": 2.0}, "harvest must be in"),
    ({"harvest": -0.1}, "harvest must be in"),
])
def test_tank_config_is_checked_and_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match="^" + re.escape(field)):
        TankConfig(**kwargs)


def test_tank_config_bounds_are_inclusive():
    """A tank may start full, or empty on its floor, and may harvest all or none."""
    for kwargs in ({"initial": 4e-3, "maximum": 4e-3}, {"floor": 2e-3, "initial": 2e-3},
                   {"floor": 0.0}, {"harvest": 0.0}, {"harvest": 1.0}):
        TankConfig(**kwargs)


def test_a_tank_reports_its_last_scale():
    tank = _tank(2e-3)
    assert tank.last_scale == 1.0                               # nothing scaled yet
    tank.scale(1.0, 0.0)
    assert 0.0 < tank.last_scale < 1.0
    tank.scale(-1.0, 0.0)                                       # extraction: unscaled
    assert tank.last_scale == 1.0


def test_an_empty_tank_lets_no_energy_into_the_master_but_takes_energy_out():
    cfg = MasterConfig(reproject=False, tank=TankConfig(initial=1e-4, floor=1e-4,
                                                        maximum=1e-3, harvest=0.0))
    node = MasterNode(cfg, x0=np.array([0.02, 0.0, 0, 0, 0, 0]))
    node.receive_force(np.array([1.0, 0.0]), 0.0)         # along r_m: would inject
    for k in range(100):
        node.step(k * 1e-3, np.zeros(6))
    assert node.energy.coupling <= 1e-15 and node.tank.last_scale == 0.0
    node.receive_force(np.array([-1.0, 0.0]), 0.1)        # against r_m: extracts, stored
    for k in range(100, 200):
        node.step(k * 1e-3, np.zeros(6))
    assert node.energy.coupling < 0 and node.tank.level > 1e-4


# ---- closed loop ------------------------------------------------------------------------------

def _fig4_world(seed: int):
    rng = np.random.default_rng([4, seed])
    angle = rng.uniform(0.0, 2.0 * np.pi)
    centre = (fig4.CLUSTER_OFFSET_M * np.cos(angle), fig4.CLUSTER_OFFSET_M * np.sin(angle))
    features = world.feature_cluster(rng, fig4.N_FEATURES, fig4.CLUSTER_HALF_WIDTH_M, centre)
    return features, int(rng.integers(2**31))


def _session(condition: str, delay_ms: float, duration_s: float, seed: int = 0):
    features, intention_seed = _fig4_world(seed)
    config = delay.session_config(condition, delay_ms, duration_s)
    operator = HumanArm(ArmParams(), WanderIntention(np.random.default_rng(intention_seed)),
                        config.master.velocity_scale)
    session = TeleopSession(config, features, operator, seed)
    session.run()
    return session


@pytest.mark.slow
@pytest.mark.parametrize("delay_ms", DELAYS_MS)
def test_with_the_tank_the_coupling_never_delivers_more_than_was_available(delay_ms):
    """Checked after every 1 kHz tick (TeleopSession._check_energy), jitter 20 %, 5 % loss."""
    session = _session("tank", delay_ms, 10.0)
    tank = session.master.tank
    print(f"{delay_ms} ms: delivered {tank.delivered:.3e}, available {tank.available:.3e}, "
          f"lowest level {session.tank_min_level:.3e}")
    assert session.energy_violation == 0.0
    assert session.tank_min_level >= tank.config.floor - 1e-15


@pytest.mark.slow
@pytest.mark.parametrize("delay_ms", (200, 500, 1000))
def test_without_the_tank_a_delay_of_200_ms_or_more_injects_energy(delay_ms):
    session = _session("no_tank", delay_ms, 10.0)
    print(f"{delay_ms} ms without a tank: violation {session.energy_violation:.3e}")
    assert session.energy_violation > 1e-3      # the tank's whole initial energy is 2e-3


@pytest.mark.slow
@pytest.mark.parametrize("delay_ms", DELAYS_MS)
def test_a_released_master_with_the_tank_comes_to_rest_and_the_uav_stops(delay_ms):
    """Proposition 2 with the tank on a delayed link: F_h = 0, the master starts displaced."""
    features, _ = _fig4_world(1)
    config = delay.session_config("tank", delay_ms, 30.0)
    x0 = np.array([0.03, -0.02, 0.01, 0.05, -0.05, 0.02])
    session = TeleopSession(config, features, ReleasedMaster(), seed=1, x_m0=x0)
    rec = session.run().arrays()
    r_end = np.linalg.norm(session.master.device.r)
    v_end = np.linalg.norm(session.uav.velocity)
    print(f"{delay_ms} ms: |r_m| {r_end:.2e}, |v_uav| {v_end:.2e}, violation "
          f"{session.energy_violation:.1e}")
    assert r_end < 1e-3 and v_end < 0.05
    assert session.energy_violation == 0.0
    late = rec["t"] > 25.0
    moved = np.linalg.norm(rec["uav_xy"][late][-1] - rec["uav_xy"][late][0])
    assert moved < 0.25


def test_the_tank_harvests_the_dissipation_of_the_operators_own_push():
    """The damping dissipates what the operator's force drives through it too: with no coupling
    force, what the tank takes in is the operator's port work minus the master's storage gain
    (F_h^T r integrated, H_m' = F^T r - r^T D r / rho)."""
    cfg = MasterConfig(tank=TankConfig(initial=0.0, maximum=10.0, floor=0.0))
    node = MasterNode(cfg)
    node.feedback_enabled = False
    f_h = np.array([0.5, -0.3, 0.2, 1e-3, 0.0, -2e-3])
    for k in range(2000):
        node.step(k * 1e-3, f_h)
    dissipated = node.energy.human - node.storage()
    assert dissipated > 0.1 * node.energy.human
    assert node.tank.harvested == pytest.approx(dissipated, rel=1e-6)
