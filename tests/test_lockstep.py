"""The lockstep runtime: scheduling on a simulated clock and bit-for-bit determinism per seed."""

from __future__ import annotations

import numpy as np

from activeteleop.services.operator.arm import ArmParams, HumanArm, WanderIntention
from activeteleop.services.runtime.lockstep import LockstepRuntime
from activeteleop.services.runtime.session import SessionConfig, TeleopSession
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig


def test_tasks_run_at_their_rates_on_the_simulated_clock():
    rt = LockstepRuntime(1000.0)
    calls: dict[str, list[float]] = {"fast": [], "cam": []}
    rt.every(1000.0, lambda t: calls["fast"].append(t))
    rt.every(30.0, lambda t: calls["cam"].append(t))
    rt.run(2.0)
    assert len(calls["fast"]) == 2000
    assert len(calls["cam"]) == 60
    gaps = np.diff(calls["cam"])
    assert np.all(np.abs(gaps - 1 / 30) <= 1e-3 + 1e-12)
    assert rt.now == 2.0


def _session(seed: int, feedback: bool = True) -> TeleopSession:
    rng = np.random.default_rng(seed)
    features = world.feature_cluster(rng, 8, half_width=10.0)
    config = SessionConfig(duration_s=3.0, camera=CameraConfig(always_in_view=True),
                           feedback=feedback)
    operator = HumanArm(ArmParams(), WanderIntention(np.random.default_rng(seed), ramp_s=0.0),
                        config.master.velocity_scale)
    return TeleopSession(config, features, operator, seed)


def test_same_seed_gives_identical_runs_and_another_seed_does_not():
    a = _session(7).run().arrays()
    b = _session(7).run().arrays()
    c = _session(8).run().arrays()
    for key in ("uav_xy", "chi_hat", "f_a", "r_m"):
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["uav_xy"], c["uav_xy"])


def test_feedback_off_sends_no_force_to_the_master():
    rec = _session(3, feedback=False).run().arrays()
    assert np.all(rec["f_m"] == 0.0)
    assert np.any(rec["f_a"] != 0.0)  # the estimator still computes it
    rec_on = _session(3, feedback=True).run().arrays()
    assert np.any(rec_on["f_m"] != 0.0)
