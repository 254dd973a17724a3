"""A recorded lockstep run: the estimator's inputs of a deterministic session, in MCAP.

`record_lockstep_run` runs a TeleopSession whose estimator (`RecordingEstimator`) writes each
input it receives -- velocity, GPS, command, bearings, stamped with the simulated clock
(messages.nanoseconds) -- on the bus keys the live estimator subscribes to. Replayed offline
the recording gives the session's estimates back bit for bit (tests/test_replay.py); replayed
into a live estimator it measures how faithfully the live service keeps stamp order
(tools/bench/replay_order.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from activeteleop.protocol import codec, keys, messages
from activeteleop.services.estimator.node import EstimatorNode
from activeteleop.services.recorder.recorder import McapRecorder


class RecordingEstimator(EstimatorNode):
    """An EstimatorNode that records each of its inputs (stamped with the simulated time) on
    the bus keys the live estimator subscribes to, then runs it."""

    def __init__(self, config, recorder: McapRecorder, vehicle: str = "uav1") -> None:
        super().__init__(config)
        self.recorder = recorder
        self.vehicle = vehicle
        self.stampers = {k: codec.HeaderStamper(k) for k in ("v", "gps", "cmd", "b")}
        self.n = 0

    def _rec(self, service: str, topic: str, msg, t: float) -> None:
        ns = messages.nanoseconds(t)
        key = keys.key(self.vehicle, service, topic)
        self.recorder.write(key, codec.encode(msg), ns, ns, self.n)
        self.n += 1

    def on_velocity(self, t, v_world):
        msg = messages.velocity_measurement(self.stampers["v"].header(messages.nanoseconds(t)),
                                            v_world, self.config.velocity_cov)
        self._rec("uav-sim", "velocity", msg, t)
        return super().on_velocity(t, v_world)

    def on_gps(self, t, position):
        msg = messages.gps_fix(self.stampers["gps"].header(messages.nanoseconds(t)), position,
                               self.config.gps_cov)
        self._rec("uav-sim", "gps", msg, t)
        return super().on_gps(t, position)

    def on_command(self, t, v_s):
        msg = messages.velocity_command(self.stampers["cmd"].header(messages.nanoseconds(t)),
                                        v_s)
        self._rec("master", "command", msg, t)
        return super().on_command(t, v_s)

    def on_frame(self, t, feature_ids, bearings):
        msg = messages.bearings(self.stampers["b"].header(messages.nanoseconds(t)), feature_ids,
                                bearings)
        self._rec("vision", "bearings", msg, t)
        return super().on_frame(t, feature_ids, bearings)


def record_lockstep_run(path: Path, seed: int = 3, vehicle: str = "uav1"):
    """A deterministic 5 s lockstep run (8 features in view, the simulated operator, 1 kHz
    velocity and commands, 30 Hz images) whose estimator inputs are recorded into path;
    returns (session, record)."""
    from activeteleop.services.operator.arm import ArmParams, HumanArm, WanderIntention
    from activeteleop.services.runtime.session import SessionConfig, TeleopSession
    from activeteleop.services.uav_sim import world
    from activeteleop.services.uav_sim.camera import CameraConfig

    rng = np.random.default_rng(seed)
    features = world.feature_cluster(rng, 8, half_width=10.0)
    config = SessionConfig(duration_s=5.0, camera=CameraConfig(always_in_view=True))
    operator = HumanArm(ArmParams(), WanderIntention(np.random.default_rng(seed), ramp_s=0.0),
                        config.master.velocity_scale)
    session = TeleopSession(config, features, operator, seed)
    recorder = McapRecorder(path, chunk_size=64 * 1024)
    session.estimator = RecordingEstimator(config.estimator, recorder, vehicle)
    try:
        record = session.run()
    finally:
        recorder.close()
    return session, record
