"""Propositions 1 and 2 of Sec. IV and the safety rules of the master, the UAV and the link.

Proposition 1 (passivity w.r.t. (r_m, F_h)) is checked along simulated 1 kHz trajectories of
MasterNode; Proposition 2 (F_h = 0 => r_m -> 0 and the UAV stops) on the full closed loop
TeleopSession with the estimator in the loop.

Tolerance of the Proposition 1 check
------------------------------------
The device is advanced exactly (ZOH) over each tick k of length dt with the force
F_k = F_h,k + F_m,k held, so with I_k = integral of r_m over the tick

    H(t_{k+1}) - H(t_k) = F_k^T I_k - integral of r^T D r / rho      (exact).

MasterNode accumulates E_h = sum F_h,k^T (r_k + r_{k+1}) / 2 dt (trapezoid). Summing,

    E_h(t) - [H(t) - H(0)] = E_diss(t) - W_c(t) + e_trap(t),

E_diss >= 0 the device's dissipation, W_c = sum F_m,k^T I_k the work of the coupling and
e_trap the trapezoid error of the human port. Proposition 1 is W_c = 0. In the sampled loop it
is not exactly zero: with reproject=True the node makes F_m,k orthogonal to Q r_k at the start
of the tick, but r moves during the tick while F_m is held, so

    |W_c,k| = |F_m,k^T integral (r(s) - r_k) ds| <= dt^2 / 2 |F_m| sup |Q r'|.

With M r' + D r = rho F (equal M, D on the two coupled DOFs) and |Q r| <= r_max =
rho (F_max + F_h,max) / d (|Q r| cannot grow beyond that level, and r_0 starts below it),
sup |Q r'| <= (rho (F_max + F_h,max) + d r_max) / m = 2 rho (F_max + F_h,max) / m, hence

    tol(t) = ZOH_RATE * t + SLACK,  ZOH_RATE = dt rho F_max (F_max + F_h,max) / m.

With dt = 1 ms, rho = 1e-3, m = 0.05 kg, F_max = 3.3 N (device peak force, the node's clamp)
and F_h,max = 0.3 sqrt(2) N, ZOH_RATE = 2.46e-4 N m s per second, i.e. 2.0e-3 over the 8 s
runs (max |H_m(t) - H_m(0)| is 5e-4 to 8e-2 in them). SLACK = 1e-7 covers e_trap
(<= N dt^3 / 12 |F_h| sup|r''|, with r'' = -(D/M) r' inside a tick: < 1e-8 over 8000 ticks)
and rounding (~1e-14).

This bounds the *coupling's* contribution, so the check "E_h >= H(t) - H(0) - tol(t)" fails as
soon as the coupling injects more energy than tol plus what the device dissipates. A force
parallel to r_m at the device's peak force injects ~3.3 N * 0.02 m = 0.07 per second, 300x
ZOH_RATE (test_prop1_check_detects_energy_injecting_coupling). A weaker injection can hide
behind the dissipation E_diss, which the inequality (15) cannot see; the sharper check of the
coupling port |E_c(t)| <= tol(t) (the step (14) -> (15) of the proof, F_m^T r_m = 0) catches it
(test_weak_injection_hidden_by_dissipation_is_caught_by_port_check).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from activeteleop.services.common import coupling
from activeteleop.services.common.coupling import DOF
from activeteleop.services.master.device import DeviceParams
from activeteleop.services.master.node import MasterConfig, MasterNode
from activeteleop.services.operator.arm import ReleasedMaster
from activeteleop.services.runtime.session import SessionConfig, TeleopSession
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.services.uav_sim.kinematics import UAV, UAVConfig
from activeteleop.services.uav_sim.world import single_offset_feature

PARAMS = DeviceParams()
DT = 1e-3
M_T = float(PARAMS.mass[0])
D_T = float(PARAMS.damping[0])
F_MAX = PARAMS.max_force

#: operator force: each DOF a mean of 3 sinusoids, so |F_h,i| <= its amplitude
F_H_AMPLITUDE = np.array([0.3, 0.3, 0.3, 0.002, 0.002, 0.002])
F_H_MAX_Q = float(np.hypot(*F_H_AMPLITUDE[:2]))

ZOH_RATE = DT * PARAMS.rho * F_MAX * (F_MAX + F_H_MAX_Q) / M_T
SLACK = 1e-7
DURATION = 8.0
FRAME_TICKS = 33  # the estimator's F_a arrives every ~33 ms (30 Hz camera)
GAIN = 3.0  # k * force_scale of the estimator, N s/m


def tolerance(t: np.ndarray) -> np.ndarray:
    return ZOH_RATE * t + SLACK


def test_tolerance_assumptions():
    """The derivation above assumes equal M and D on the two coupled DOFs and r_0 below r_max."""
    assert PARAMS.mass[0] == PARAMS.mass[1] and PARAMS.damping[0] == PARAMS.damping[1]
    assert MasterConfig().rate_hz == 1.0 / DT
    assert PARAMS.rho * (F_MAX + F_H_MAX_Q) / D_T > 0.05 * np.sqrt(2)  # r_0 drawn in +-0.05
    assert abs(ZOH_RATE - 2.46e-4) < 2.46e-6


@dataclass
class Trajectory:
    t: np.ndarray  # time at the end of each tick
    e_h: np.ndarray  # node's integral of F_h^T r_m dt
    e_c: np.ndarray  # node's integral of F_m^T r_m dt
    h: np.ndarray  # H_m(t) - H_m(0)
    e_diss: np.ndarray  # trapezoid of r^T D r / rho
    f_m_max: float

    def prop1_margin(self) -> np.ndarray:
        """E_h - (H(t) - H(0)) + tol(t): Proposition 1 holds at a tick where this is >= 0."""
        return self.e_h - self.h + tolerance(self.t)

    def port_margin(self) -> np.ndarray:
        """tol(t) - |E_c(t)|: the coupling port is lossless (F_m^T r_m = 0) where >= 0."""
        return tolerance(self.t) - np.abs(self.e_c)


def operator_force(rng: np.random.Generator, n: int) -> np.ndarray:
    """Smooth seeded F_h (n, 6): per DOF the mean of 3 sinusoids with periods 2..20 s."""
    periods = rng.uniform(2.0, 20.0, (DOF, 3))
    phases = rng.uniform(0.0, 2 * np.pi, (DOF, 3))
    t = np.arange(n)[:, None, None] * DT
    return F_H_AMPLITUDE * np.sin(2 * np.pi * t / periods + phases).mean(axis=2)


def simulate(
    seed: int,
    *,
    reproject: bool = True,
    stale_ticks: int = 0,
    law: str = "assistive",
    parallel_force: float = F_MAX,
    duration: float = DURATION,
    start: str = "offset",
) -> Trajectory:
    """MasterNode at 1 kHz with random F_h; every FRAME_TICKS a new F_a arrives, computed from a
    random J_bar and the slave velocity `stale_ticks` ticks old. law="parallel" sends instead
    parallel_force along v_s: an energy-injecting coupling (negative control). start="rest"
    starts the device at rest at the origin (no dissipation yet: the hardest case for (15)),
    "offset" at a random pose in +-0.05."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-0.05, 0.05, DOF)
    if start == "rest":
        x0[:] = 0.0
    node = MasterNode(MasterConfig(reproject=reproject), x0)
    n = int(round(duration / DT))
    f_h = operator_force(rng, n)
    d = np.asarray(PARAMS.damping)
    h0 = node.storage()
    v_hist = np.zeros((n, 2))
    out = {k: np.empty(n) for k in ("e_h", "e_c", "h", "e_diss")}
    e_diss = 0.0
    f_m_max = 0.0
    r_prev = node.device.r
    for k in range(n):
        t = k * DT
        v_hist[k] = node.slave_velocity()
        if k % FRAME_TICKS == 0:
            v_used = v_hist[max(0, k - stale_ticks)]
            if law == "assistive":
                f_a = coupling.assistive_force(rng.normal(size=2), v_used, GAIN, F_MAX)
            else:
                speed = np.linalg.norm(v_used)
                f_a = parallel_force * v_used / speed if speed > 0 else np.zeros(2)
            node.receive_force(f_a, t)
        step = node.step(t, f_h[k])
        f_m_max = max(f_m_max, float(np.linalg.norm(step.f_m)))
        r = step.r_m
        e_diss += 0.5 * DT * (r_prev @ (d * r_prev) + r @ (d * r)) / PARAMS.rho
        r_prev = r
        out["e_h"][k] = node.energy.human
        out["e_c"][k] = node.energy.coupling
        out["h"][k] = node.storage() - h0
        out["e_diss"][k] = e_diss
    return Trajectory(t=(np.arange(n) + 1) * DT, f_m_max=f_m_max, **out)


# ---- Proposition 1 ------------------------------------------------------------------------

SEEDS = [0, 1, 2]


@pytest.mark.parametrize("start", ["rest", "offset"])
@pytest.mark.parametrize("stale_ticks", [0, 100], ids=["fresh-v_s", "v_s-100ms-stale"])
@pytest.mark.parametrize("seed", SEEDS)
def test_proposition1_passive_wrt_r_m_and_f_h(seed, stale_ticks, start):
    """At every tick: integral of F_h^T r_m dt >= H_m(t) - H_m(0) - tol(t) (15), and the
    coupling port does no work beyond tol(t).

    Measured (seeds 0-2, 8 s): without the tolerance (15) is violated from rest by the ZOH
    leak, worst E_h - (H(t) - H(0)) = -3.4e-5 (seed 0, t = 4.1 s, where tol = 1.0e-3); at no
    tick does the deficit exceed 31 % of tol(t), and |E_c| stays below 42 % of tol(t). From an
    offset pose the dissipation dominates and E_h - (H(t) - H(0)) >= +2e-5 throughout.
    """
    traj = simulate(seed, stale_ticks=stale_ticks, start=start)
    # the coupling really acted, near the device's peak force
    assert traj.f_m_max > 0.5 * F_MAX
    assert np.all(traj.prop1_margin() >= 0.0), traj.prop1_margin().min()
    assert np.all(traj.port_margin() >= 0.0), traj.port_margin().min()
    # the energy accounting of the node is consistent with the storage (the balance
    # H(t) - H(0) = E_h + E_c - E_diss holds to the trapezoid error, measured <= 6e-8)
    residual = traj.e_h + traj.e_c - traj.e_diss - traj.h
    assert np.abs(residual).max() <= 1e-6
    # and not trivially: energy flowed through the operator port and the storage moved (the
    # power of the check itself is shown by the negative controls below)
    gross_human = np.abs(np.diff(traj.e_h, prepend=0.0)).sum()
    assert gross_human > 1e3 * SLACK
    assert np.abs(traj.h).max() > 1e3 * SLACK


def test_prop1_check_detects_energy_injecting_coupling():
    """Negative control: a coupling force along v_s (parallel to Q r_m, at F_max) injects
    energy and the very same check must fail, by far and early (measured: first violation
    at 41 ms, worst margin -1.7, i.e. ~900 tol(T))."""
    traj = simulate(0, reproject=False, law="parallel", parallel_force=F_MAX, start="rest")
    margin = traj.prop1_margin()
    assert margin.min() < -100 * tolerance(DURATION)
    assert traj.t[np.argmax(margin < 0.0)] < 0.5
    assert np.all(traj.port_margin()[traj.t > 0.1] < 0.0)


def test_weak_injection_hidden_by_dissipation_is_caught_by_port_check():
    """A weak parallel force (0.05 N) from an offset pose injects less than the device
    dissipates, so (15) still holds, but the lossless-coupling check F_m^T r_m = 0 fails
    (measured E_c(T) = 6.1e-3 = 3.1 tol(T))."""
    traj = simulate(0, reproject=False, law="parallel", parallel_force=0.05, start="offset")
    assert np.all(traj.prop1_margin() >= 0.0)
    assert traj.port_margin().min() < -tolerance(DURATION)
    assert traj.e_c[-1] > 2 * tolerance(DURATION)


def test_stale_force_without_reprojection_breaks_passivity():
    """Why the node reprojects: F_a computed from a v_s 100 ms old and held for 33 ms is no
    longer orthogonal to the current v_s, does work on the master, and from rest even (15)
    fails (measured: worst margin -4.6e-3, first violation at 3 ms)."""
    traj = simulate(0, reproject=False, stale_ticks=100, start="rest")
    assert traj.port_margin().min() < -tolerance(DURATION)
    assert traj.prop1_margin().min() < 0.0


def test_node_energy_integral_matches_exact_integral():
    """The node's trapezoid E_h against the exact integral of F_h^T r over each tick: inside a
    tick r obeys M r' + D r = rho F with F constant, so r(s) = r_inf + (r_k - r_inf) e^{-a s}."""
    rng = np.random.default_rng(11)
    node = MasterNode(MasterConfig(), rng.uniform(-0.03, 0.03, DOF))
    n = 3000
    f_h = operator_force(rng, n)
    a = PARAMS.damping / PARAMS.mass
    exact = 0.0
    for k in range(n):
        t = k * DT
        if k % FRAME_TICKS == 0:
            node.receive_force(
                coupling.assistive_force(rng.normal(size=2), node.slave_velocity(), GAIN, F_MAX),
                t,
            )
        f_m = node.coupling_force(t)
        r0 = node.device.r
        r_inf = PARAMS.rho * (f_h[k] + f_m) / PARAMS.damping
        integral_r = r_inf * DT + (r0 - r_inf) * (-np.expm1(-a * DT)) / a
        node.step(t, f_h[k])
        exact += float(f_h[k] @ integral_r)
    assert node.energy.human == pytest.approx(exact, rel=1e-9, abs=1e-9)


# ---- Proposition 2: F_h = 0 => r_m -> 0 and the UAV stops -----------------------------------

TAU = M_T / D_T  # 5 s
P2_DURATION = 40.0
P2_X0 = np.array([0.03, -0.02, 0.01, 0.05, -0.05, 0.02])


@pytest.fixture(scope="module", params=[1, 2], ids=["seed1", "seed2"])
def released_session(request):
    seed = request.param
    features = single_offset_feature(np.random.default_rng(seed))
    config = SessionConfig(
        duration_s=P2_DURATION, camera=CameraConfig(always_in_view=True), feedback=True
    )
    session = TeleopSession(config, features, ReleasedMaster(), seed=seed, x_m0=P2_X0)
    record = session.run().arrays()
    return session, record


@pytest.mark.slow
def test_proposition2_r_m_vanishes_and_uav_stops(released_session):
    session, rec = released_session
    kappa = session.config.master.velocity_scale
    t = rec["t"]
    r_end = session.master.device.r
    assert np.linalg.norm(r_end) < 1e-4  # |r_0| = 0.068 -> about 2.3e-5 after 8 tau
    assert np.linalg.norm(session.uav.velocity) < 5e-3
    assert np.linalg.norm(rec["v_s"][-1]) < 5e-3
    # x -> Lambda: Q r_m -> 0 and x_s converges. |Q r| decays as exp(-t/tau), so what is left
    # to travel after t is at most kappa tau |Q r(t)|.
    travelled = np.linalg.norm(rec["uav_xy"][-1] - rec["uav_xy"][0])
    assert travelled > 5.0
    last_5s = np.linalg.norm(rec["uav_xy"][-1] - rec["uav_xy"][t >= t[-1] - 5.0][0])
    assert last_5s < 0.02
    assert kappa * TAU * np.linalg.norm(r_end[:2]) < 0.01


@pytest.mark.slow
def test_proposition2_feedback_adds_no_dynamics(released_session):
    """The assistive force acted (non-zero, it bent the path), yet |Q r_m| decays at exactly
    the rate of the released precompensated master, exp(-t D/M): F_a only rotates r_m."""
    session, rec = released_session
    kappa = session.config.master.velocity_scale
    t = rec["t"]
    assert np.abs(rec["f_a"]).max() > 0.1
    assert np.abs(rec["f_m"]).max() > 0.1
    q_r0 = np.linalg.norm(P2_X0[:2])  # r_0 = x_0 (rho lambda = 1, device at rest)
    # the record is taken with the image at t, before the master tick at t: r_m at t
    expected = q_r0 * np.exp(-t / TAU)
    np.testing.assert_allclose(np.linalg.norm(rec["r_m"], axis=1), expected, rtol=1e-3)  # 4e-4
    # path length kappa tau |Q r_0| (1 - e^{-T/tau}) as without feedback, but a bent path
    steps = np.linalg.norm(np.diff(rec["uav_xy"], axis=0), axis=1)
    path = kappa * TAU * q_r0 * (1 - np.exp(-t[-1] / TAU))
    assert steps.sum() == pytest.approx(path, rel=2e-3)  # measured 3e-4
    straight_end = kappa * TAU * P2_X0[:2] * (1 - np.exp(-t[-1] / TAU))
    assert np.linalg.norm(rec["uav_xy"][-1] - straight_end) > 0.1


@pytest.mark.slow
def test_proposition2_energy_bounded(released_session):
    """F_h = 0: the operator port does nothing and H_m decays at the dissipation rate,
    H(t) <= H(0) exp(-2 t/tau) + (bound on the coupling's ZOH work up to t). The bound uses the
    recorded F_a: in the frame interval after the image at t_i the node applies at most
    |F_a(t_i)| (reprojection only shrinks it), so per tick |W_c| <= dt^2/2 |F_a| sup |Q r'| with
    sup |Q r'| <= (rho |F_a| + d |Q r|) / m, |Q r| <= 1.01 |Q r_0| (decay checked above)."""
    session, rec = released_session
    t = rec["t"]
    assert np.all(rec["energy_human"] == 0.0)
    h = rec["storage"]
    h0 = float(np.asarray(PARAMS.mass) @ P2_X0**2) / (2 * PARAMS.rho)
    f_a = np.linalg.norm(rec["f_a"], axis=1)
    q_r_max = 1.01 * np.linalg.norm(P2_X0[:2])
    assert np.all(np.linalg.norm(rec["r_m"], axis=1) <= q_r_max)
    ticks_per_frame = np.diff(np.concatenate([t, [t[-1] + FRAME_TICKS * DT]])) / DT
    per_frame = ticks_per_frame * DT**2 / 2 * f_a * (PARAMS.rho * f_a + D_T * q_r_max) / M_T
    zoh_bound = np.concatenate([[0.0], np.cumsum(per_frame)[:-1]])  # up to each record
    assert np.all(h <= h0 * np.exp(-2 * t / TAU) + zoh_bound + 1e-12)
    assert np.all(np.diff(h) <= np.diff(zoh_bound) + 1e-12)  # non-increasing up to the leak
    assert np.all(np.abs(rec["energy_coupling"]) <= zoh_bound[-1] + 1e-12)
    assert h[-1] < 1e-6 * h0


# ---- safety rules ------------------------------------------------------------------------


def held_node(x0=(0.02, 0.01)) -> MasterNode:
    x = np.zeros(DOF)
    x[:2] = x0
    return MasterNode(MasterConfig(), x)


def test_master_drops_force_after_200_ms():
    node = held_node()
    node.receive_force(np.array([-0.5, 1.0]), 0.0)
    applied = []
    for k in range(400):
        applied.append(np.linalg.norm(node.step(k * DT, np.zeros(DOF)).f_m))
    applied = np.array(applied)
    assert np.all(applied[:200] > 0.1)  # ticks at t < 0.2 s: the force is applied
    assert np.all(applied[201:] == 0.0)  # no force newer than 200 ms: zero


def test_master_force_holds_until_exactly_the_timeout_and_the_latest_of_a_stamp_wins():
    node = held_node()
    node.receive_force(np.array([0.0, 1.0]), 0.0)
    node.receive_force(np.array([0.0, 2.0]), 0.0)      # same stamp: the later one is held
    assert node.coupling_force(0.2)[:2] @ np.array([0.0, 1.0]) > 1.5   # 200 ms old: kept
    assert not node.coupling_force(0.2 + 1e-9).any()


def test_master_new_force_refreshes_timeout_but_older_stamp_does_not():
    node = held_node()
    node.receive_force(np.array([0.0, 1.0]), 1.0)
    node.receive_force(np.array([1.0, 0.0]), 0.5)  # out-of-order, older: ignored
    assert node.coupling_force(1.15)[:2] == pytest.approx(
        coupling.null_space_projector(node.slave_velocity()) @ [0.0, 1.0]
    )
    assert not node.coupling_force(1.25).any()
    node.receive_force(np.array([0.0, 1.0]), 1.2)
    assert np.linalg.norm(node.coupling_force(1.35)) > 0.1
    assert not node.coupling_force(1.41).any()


def test_master_ignores_non_finite_force_and_clamps_large_one():
    node = held_node()
    node.receive_force(np.array([0.0, 1.0]), 0.0)
    node.receive_force(np.array([np.nan, 1.0]), 0.1)
    node.receive_force(np.array([np.inf, 0.0]), 0.1)
    node.receive_force(np.array([1.0, 2.0, 3.0]), 0.1)  # wrong shape
    # the NaN messages neither replaced the force nor refreshed its time stamp
    assert np.linalg.norm(node.coupling_force(0.15)) > 0.1
    assert not node.coupling_force(0.25).any()
    node.receive_force(np.array([0.0, -100.0]), 0.3)
    f = node.coupling_force(0.3)
    assert np.linalg.norm(f) <= F_MAX * (1 + 1e-12)
    assert f[1] < 0.0


def test_master_feedback_disabled_gives_zero_force():
    node = held_node()
    node.feedback_enabled = False
    node.receive_force(np.array([0.0, 1.0]), 0.0)
    assert not node.coupling_force(0.0).any()
    assert not node.step(0.0, np.zeros(DOF)).f_m.any()


def test_master_slave_velocity_clamped_to_max_speed():
    node = held_node((0.3, -0.4))  # kappa |Q r| = 25 m/s
    v = node.slave_velocity()
    assert np.linalg.norm(v) == pytest.approx(node.config.max_speed)
    np.testing.assert_allclose(v / np.linalg.norm(v), [0.6, -0.8])
    assert np.linalg.norm(node.step(0.0, np.zeros(DOF)).v_s) <= node.config.max_speed + 1e-12


def make_uav() -> UAV:
    return UAV(UAVConfig(), np.random.default_rng(0))


def test_uav_hovers_without_command_newer_than_500_ms():
    uav = make_uav()
    dt = 1e-3
    uav.command(np.array([1.0, -2.0]), 0.0)
    positions = []
    for k in range(1000):
        uav.step(k * dt, dt)
        positions.append(uav.xy.copy())
    positions = np.array(positions)
    moving = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert np.all(moving[:499] > 0.0)  # until t = 0.5 s it flies the command
    assert np.all(moving[501:] == 0.0)  # afterwards it hovers
    np.testing.assert_array_equal(uav.velocity, [0.0, 0.0])
    # a stale command does not come back by itself
    uav.step(2.0, dt)
    np.testing.assert_array_equal(uav.velocity, [0.0, 0.0])


def test_uav_never_moves_before_first_command():
    uav = make_uav()
    uav.step(0.0, 0.1)
    np.testing.assert_array_equal(uav.xy, [0.0, 0.0])


def test_uav_clamps_command_to_max_speed_keeping_direction():
    uav = make_uav()
    uav.command(np.array([30.0, 40.0]), 0.0)
    assert np.linalg.norm(uav.velocity) == pytest.approx(uav.config.max_speed)
    np.testing.assert_allclose(uav.velocity / np.linalg.norm(uav.velocity), [0.6, 0.8])
    uav.command(np.array([1.0, 1.0]), 0.001)  # below the limit: untouched
    np.testing.assert_array_equal(uav.velocity, [1.0, 1.0])


@pytest.mark.parametrize(
    "bad",
    [[np.nan, 0.0], [0.0, np.inf], [-np.inf, np.nan], [1.0, 2.0, 3.0]],
    ids=["nan", "inf", "both", "shape"],
)
def test_uav_ignores_invalid_commands(bad):
    uav = make_uav()
    uav.command(np.array([1.0, 0.0]), 0.0)
    dt = 1e-3
    for k in range(1000):  # a stream of invalid commands ...
        uav.command(np.array(bad), k * dt)
        uav.step(k * dt, dt)
        if k < 400:
            # ... does not replace the last valid command ...
            np.testing.assert_array_equal(uav.velocity, [1.0, 0.0])
    # ... nor keep it alive: the UAV hovers after the time-out
    np.testing.assert_array_equal(uav.velocity, [0.0, 0.0])
    assert np.all(np.isfinite(uav.xy))
    assert uav.xy[0] == pytest.approx(0.5, abs=2e-3)
