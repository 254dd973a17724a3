"""`activeteleop run link`: an impaired radio link between the ground station and the vehicle.

The ground side (the master station) runs under a vehicle id of its own, ``ground`` (e.g.
``uav1-ground``: `env = { ACTIVETELEOP_VEHICLE = "uav1-ground" }` in the stack file), so its
keys never meet the vehicle's. This relay forwards, byte for byte and with the Zenoh encoding:

- up, ``activeteleop/v1/<ground>/<topic>`` -> ``activeteleop/v1/<air>/<topic>`` for each
  pattern of ``up`` (default ``master/*``: the commands and the master's state),
- down, ``activeteleop/v1/<air>/<topic>`` -> ``activeteleop/v1/<ground>/<topic>`` for each
  pattern of ``down`` (default the force, the UAV state and the vehicle status),

each direction through its own runtime.link.ImpairedLink: half the round-trip ``delay_ms``,
jitter uniform in [0, ``jitter_ms`` / 2], ``loss``, ``reorder``, seeded by ``seed``. Headers
are not touched: the receivers judge freshness from the original stamps, so their own
time-outs (the UAV's 500 ms on commands, the master's ``force_timeout_s`` on forces) apply to
the delayed messages as they would on a real link; raise them in the stack for long delays.
"""

from __future__ import annotations

import logging
import sys
import threading
from dataclasses import dataclass

import numpy as np

from activeteleop.protocol import keys
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.link import ImpairedLink, round_trip
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import ZenohNode

SERVICE = "link"
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LinkSettings:
    ground: str = "uav1-ground"
    up: tuple[str, ...] = ("master/*",)
    down: tuple[str, ...] = ("estimator/force", "uav-sim/state", "mavlink-bridge/vehicle")
    delay_ms: float = 200.0
    jitter_ms: float = 40.0
    loss: float = 0.05
    reorder: bool = False
    seed: int = 1


def check_settings(s: LinkSettings, air: str) -> LinkSettings:
    """s, or ValueError naming the field (the types were checked by
    settings.load_settings; these are the values)."""
    for name in ("up", "down"):
        if not all(getattr(s, name)):
            raise ValueError(f"{SERVICE}.{name}: empty topic pattern in {getattr(s, name)!r}")
    if s.ground == air:
        raise ValueError(f"{SERVICE}.ground must be a vehicle id other than {air!r}, "
                         f"got {s.ground!r}")
    try:
        round_trip(s.delay_ms * 1e-3, s.jitter_ms * 1e-3, s.loss, s.reorder)
    except ValueError as exc:
        raise ValueError(f"{SERVICE}: {exc}") from None
    return s


class Relay:
    """One direction: subscribe on one vehicle id, deliver on the other through a link."""

    def __init__(self, zn: ZenohNode, name: str, src: str, dst: str, patterns, link) -> None:
        self.zn, self.name, self.src, self.dst, self.link = zn, name, src, dst, link
        self.cond = threading.Condition()
        self.publishers: dict[str, object] = {}
        self.forwarded = 0
        base = f"{keys.PREFIX}/{keys.VERSION}/"
        self._from, self._to = f"{base}{src}/", f"{base}{dst}/"
        for p in patterns:
            zn.subscribe_raw(self._from + p, self._on_sample)
        self.thread = threading.Thread(target=self._deliver, name=f"link-{name}", daemon=True)
        self.thread.start()

    def _on_sample(self, sample) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self._from):
            return
        item = (self._to + key[len(self._from):], sample.payload.to_bytes(), sample.encoding)
        with self.cond:
            self.link.send(zenoh_node.local_time_s(), item)
            self.cond.notify()

    def _deliver(self) -> None:
        while not self.zn.stop.is_set():
            with self.cond:
                now = zenoh_node.local_time_s()
                due = self.link.receive(now)
                if not due:
                    nxt = self.link.next_due()
                    wait = 0.05 if nxt is None else min(0.05, max(0.0002, nxt - now))
                    self.cond.wait(wait)
                    continue
            for key, payload, encoding in due:
                pub = self.publishers.get(key)
                if pub is None:
                    pub = self.publishers[key] = self.zn.session.declare_publisher(
                        key, encoding=encoding, **zenoh_node.qos_options(key))
                pub.put(payload)
                self.forwarded += 1

    def join(self) -> None:
        self.thread.join(timeout=1.0)


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    zn = ZenohNode(SERVICE)
    try:
        try:
            s = load_settings(config, SERVICE, LinkSettings())  # names file, field
            try:
                s = check_settings(s, zn.vehicle)
            except ValueError as exc:
                raise ValueError(f"{config}: {exc}") from None
        except ValueError as exc:
            print(f"activeteleop run {SERVICE}: {exc}", file=sys.stderr, flush=True)
            return 2
        zn.serve_settings(s)
        cfg = round_trip(s.delay_ms * 1e-3, s.jitter_ms * 1e-3, s.loss, s.reorder)
        up_rng, down_rng = np.random.default_rng(s.seed).spawn(2)
        relays = [Relay(zn, "up", s.ground, zn.vehicle, s.up, ImpairedLink(cfg, up_rng)),
                  Relay(zn, "down", zn.vehicle, s.ground, s.down, ImpairedLink(cfg, down_rng))]
        zn.ready()
        _log.info("link %s <-> %s: round trip %.0f ms, jitter %.0f ms, loss %.0f %%%s",
                  s.ground, zn.vehicle, s.delay_ms, s.jitter_ms, 100 * s.loss,
                  ", reordering" if s.reorder else "")
        zn.stop.wait()
        zn.unsubscribe()
        for r in relays:
            r.join()
            _log.info("%s: %d sent, %d lost, %d forwarded", r.name, r.link.sent, r.link.lost,
                      r.forwarded)
    finally:
        zn.close()
    return 0
