"""An example driver of an external haptic master, in Python: the device contract of
docs/operator.md from the device's side (`python examples/external_master.py`, from a checkout
with activeteleop installed: it imports only the installed package).

A real driver (Force Dimension's SDK, OpenHaptics, CHAI3D) keeps the shape and replaces
`SimulatedHardware` with the device: the servo callback reads the stylus, applies the
precompensation (10) and the latest F_m, and publishes the sample, never waiting on the bus.
Here the hardware is the master model (7) under the precompensation (10) (MasterDevice, which
integrates both exactly) held by the simulated hand of the experiments (HumanArm with a
WanderIntention) or a steady push (``--hand east``).

- every ``--publish-every`` servo ticks: DeviceState on ``<vehicle>/device/state``;
- DeviceForce on ``<vehicle>/master/device-force``: held from its receipt for its hold_s,
  then zero;
- at the end: the samples sent, the forces received and the round trip from a sample to its
  force (p50, p99), matched by stamp.

Run it beside a master with ``operator = "external"`` (deploy/config/master-external.toml).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.common.coupling import DOF
from activeteleop.services.master.device import DeviceParams, MasterDevice
from activeteleop.services.operator.arm import (
    ArmParams,
    HumanArm,
    Intention,
    WanderIntention,
    WaypointIntention,
)
from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode, now_ns


class SimulatedHardware:
    """The device a real driver talks to: read the stylus, command a force."""

    def __init__(self, rate_hz: float, hand: str, seed: int) -> None:
        self.device = MasterDevice(DeviceParams(), 1.0 / rate_hz)
        intention: Intention
        if hand == "east":                        # a point far to the east, at 1 m/s
            intention = WaypointIntention(np.array([[1e6, 0.0]]), speed=1.0, ramp_s=1.0)
        else:
            intention = WanderIntention(np.random.default_rng(seed))
        self.hand = HumanArm(ArmParams(), intention, velocity_scale=50.0)
        self.f_m = np.zeros(DOF)

    def read(self) -> tuple[np.ndarray, np.ndarray, bool]:
        return self.device.x.copy(), self.device.xd.copy(), True

    def servo(self, t: float, f_m: np.ndarray) -> None:
        """One servo tick: the hand's force and F_m on the (precompensated) device."""
        self.f_m = f_m
        f_h = self.hand.force(t, self.device.x, self.device.xd, np.zeros(2))
        self.device.step(f_m + f_h)


class HeldForce:
    """The latest DeviceForce, rendered until hold_s after its receipt (then zero)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self._f_m = np.zeros(DOF)
        self._until = -np.inf
        self.received = 0
        self.round_trips: list[float] = []
        self._sent: dict[int, float] = {}

    def sent(self, stamp_ns: int, t: float) -> None:
        with self.lock:
            self._sent[stamp_ns] = t
            if len(self._sent) > 4096:
                self._sent.pop(next(iter(self._sent)))

    def on_force(self, msg: pb.DeviceForce) -> None:
        t = time.monotonic()
        with self.lock:
            self._f_m = np.asarray(msg.f_m, dtype=float)
            self._until = t + msg.hold_s
            self.received += 1
            sent = self._sent.pop(msg.header.stamp_ns, None)
            if sent is not None:
                self.round_trips.append(t - sent)

    def current(self, t: float) -> np.ndarray:
        with self.lock:
            return self._f_m if t <= self._until else np.zeros(DOF)


def run(rate_hz: float, duration_s: float, hand: str, seed: int, publish_every: int,
        out=print) -> dict:
    zn = ZenohNode("device")
    hardware = SimulatedHardware(rate_hz, hand, seed)
    held = HeldForce()
    try:
        pub = zn.publisher("state")
        zn.subscribe("master", "device-force", held.on_force)
        zn.ready()
        loop = Periodic(rate_hz, zn.stop)
        t0 = time.monotonic()
        tick = sent = 0
        while not zn.stop.is_set() and time.monotonic() - t0 < duration_s:
            t = time.monotonic()
            x, xd, deadman = hardware.read()
            f_m = held.current(t)
            if tick % publish_every == 0:
                stamp = now_ns()
                held.sent(stamp, t)
                pub.put(messages.device_state(pub.header(stamp), x, xd, deadman, f_m))
                sent += 1
            hardware.servo(t - t0, f_m)
            tick += 1
            loop.wait()
        # the hand lets go: a released dead-man, so the master commands zero at once
        pub.put(messages.device_state(pub.header(now_ns()), hardware.device.x,
                                      hardware.device.xd, False))
    finally:
        zn.close()
    rtt = np.array(held.round_trips) * 1e3
    summary = {"ticks": tick, "overruns": loop.overruns, "states_sent": sent,
               "forces_received": held.received,
               "round_trip_ms_p50": float(np.percentile(rtt, 50)) if rtt.size else None,
               "round_trip_ms_p99": float(np.percentile(rtt, 99)) if rtt.size else None}
    out(json.dumps(summary))
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python examples/external_master.py",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--rate", type=float, default=1000.0, help="servo rate, Hz")
    p.add_argument("--duration", type=float, default=30.0, help="seconds")
    p.add_argument("--hand", choices=("wander", "east"), default="wander")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--publish-every", type=int, default=1, help="servo ticks per DeviceState")
    args = p.parse_args(argv)
    if args.rate <= 0 or args.duration <= 0 or args.publish_every < 1:
        print("external_master: --rate and --duration must be > 0, --publish-every >= 1",
              file=sys.stderr)
        return 2
    run(args.rate, args.duration, args.hand, args.seed, args.publish_every)
    return 0


if __name__ == "__main__":
    sys.exit(main())
