"""Benchmark of the transport: our publish/subscribe path against a bare Zenoh ping-pong.

Two processes on 127.0.0.1, one Zenoh peer session each (this one listens on a free port, the
echo process `--pong` connects to it), the same sessions for both variants, in the same run:

- bare: this process `put`s the encoded message bytes on a declared zenoh publisher; the echo
  process's subscriber callback puts the received payload back unchanged on another key; this
  process's subscriber callback sets an event. Nothing is parsed.
- ours: this process stamps a new Header (HeaderStamper; for a CameraImage also the image's
  timestamp) and calls `zenoh_node.Publisher.put` (codec.encode: validation + serialisation,
  with the Zenoh encoding); the echo process receives it through `ZenohNode.subscribe`
  (codec.Decoder: parse + validation), restamps the header and publishes it again through its
  own `Publisher`; this process receives it through `ZenohNode.subscribe` as well.

Payloads: a VelocityCommand (about 40 B) and a 320 x 240 rgb8 CameraImage (about 230 kB),
the same bytes in both variants. Round trip = the time from just before the put to the
callback that receives the echo (time.perf_counter_ns), one message in flight. Bare and ours
alternate in BLOCKS blocks of ROUNDS rounds each after a warm-up, so drift in the machine's
load hits both. ratio = ours / bare of p50 (and of p99). Printed, never asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import numpy as np
from google.protobuf.message import Message

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.bench.latency import child_env, spawn, stats_ms, stop, wait_alive
from activeteleop.tools.bench.rows import write_rows

PING = "bench-ping"
PONG = "bench-pong"
PAYLOADS = {"velocity_command": ("master", "command"),
            "camera_image_320x240": ("uav-sim", "camera/image")}
ROUNDS = 500
BLOCKS = 4
WARMUP = 50
TIMEOUT_S = 2.0
TARGET_RATIO = 1.5


def bare_key(side: str, name: str) -> str:
    return f"bench/transport/bare/{side}/{name}"


def subscribe_as(zn, vehicle: str, service: str, topic: str, handler) -> None:
    """ZenohNode.subscribe on another vehicle's key (the node's vehicle is swapped for the
    call only, so the subscriber is exactly the one services use)."""
    own, zn.vehicle = zn.vehicle, vehicle
    try:
        zn.subscribe(service, topic, handler)
    finally:
        zn.vehicle = own


def sample_message(name: str, stamp_ns: int) -> Message:
    header = pb.Header(stamp_ns=stamp_ns, seq=0, source="bench")
    if name == "velocity_command":
        return messages.velocity_command(header, [0.5, -0.25])
    pixels = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    return messages.camera_image(header, pixels, "rgb8")


def restamp(msg, pub, stamp_ns: int) -> None:
    msg.header.CopyFrom(pub.header(stamp_ns))
    if isinstance(msg, pb.CameraImage):
        msg.image.timestamp.CopyFrom(messages.timestamp(stamp_ns))


def pong_main() -> int:
    """The echo process: bare and ours, every payload."""
    from activeteleop.services.runtime.zenoh_node import ZenohNode

    zn = ZenohNode("bench-pong", vehicle=PONG)
    bare_pubs, bare_subs = [], []  # references kept: the session owns them until closed
    try:
        for name, (service, topic) in PAYLOADS.items():
            bare_pub = zn.session.declare_publisher(bare_key("pong", name))
            bare_pubs.append(bare_pub)
            bare_subs.append(zn.session.declare_subscriber(
                bare_key("ping", name), lambda s, p=bare_pub: p.put(s.payload)))
            pub = zn.publisher(topic, service=service)

            def echo(msg, pub=pub) -> None:
                restamp(msg, pub, msg.header.stamp_ns)
                pub.put(msg)

            subscribe_as(zn, PING, service, topic, echo)
        zn.ready()
        zn.stop.wait()
    finally:
        for p in bare_pubs:
            p.undeclare()
        zn.close()
    return 0


class Pinger:
    """One message in flight: `round()` puts and waits for the echo; returns the RTT in ns."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.received_ns = 0

    def on_echo(self, _msg: object) -> None:
        self.received_ns = time.perf_counter_ns()
        self.event.set()

    def round(self, put) -> int:
        self.event.clear()
        start = time.perf_counter_ns()
        put()
        if not self.event.wait(TIMEOUT_S):
            raise RuntimeError("echo not received")
        return self.received_ns - start


def run() -> list[dict[str, float | int | str]]:
    from activeteleop.services.runtime import zenoh_config
    from activeteleop.services.runtime.zenoh_node import ZenohNode, now_ns
    from activeteleop.tools.bench.latency import listen_endpoint

    endpoint = listen_endpoint()
    os.environ[zenoh_config.ENV_LISTEN] = endpoint
    os.environ.pop(zenoh_config.ENV_CONNECT, None)
    zn = ZenohNode("bench-ping", vehicle=PING, install_signals=False)
    proc = spawn(["activeteleop.tools.bench.transport", "--pong"], child_env(endpoint, PONG))
    rows = []
    bare_subs = []
    try:
        wait_alive(zn.session, PONG, ("bench-pong",), [proc])
        for name, (service, topic) in PAYLOADS.items():
            pinger = Pinger()
            bare_pub = zn.session.declare_publisher(bare_key("ping", name))
            bare_subs.append(zn.session.declare_subscriber(
                bare_key("pong", name), lambda s, p=pinger: p.on_echo(s)))
            pub = zn.publisher(topic, service=service)
            subscribe_as(zn, PONG, service, topic, pinger.on_echo)
            msg = sample_message(name, now_ns())
            payload = msg.SerializeToString()

            def ours(msg=msg, pub=pub) -> None:
                restamp(msg, pub, now_ns())
                pub.put(msg)

            def bare(bare_pub=bare_pub, payload=payload) -> None:
                bare_pub.put(payload)

            time.sleep(0.3)  # subscriptions propagated
            for _ in range(WARMUP):
                pinger.round(bare)
                pinger.round(ours)
            times: dict[str, list[int]] = {"bare": [], "ours": []}
            for _ in range(BLOCKS):
                for variant, put in (("bare", bare), ("ours", ours)):
                    times[variant].extend(pinger.round(put) for _ in range(ROUNDS))
            b, o = stats_ms(times["bare"]), stats_ms(times["ours"])
            rows.append({
                "payload": name, "bytes": len(payload), "rounds": len(times["bare"]),
                "bare_p50_ms": b["p50_ms"], "bare_p99_ms": b["p99_ms"],
                "ours_p50_ms": o["p50_ms"], "ours_p99_ms": o["p99_ms"],
                "ratio": o["p50_ms"] / b["p50_ms"], "p99_ratio": o["p99_ms"] / b["p99_ms"],
            })
            bare_pub.undeclare()
    finally:
        stop(proc)
        zn.close()
    return rows


def format_table(rows: list[dict]) -> str:
    head = ("payload", "bytes", "bare_p50_ms", "bare_p99_ms", "ours_p50_ms", "ours_p99_ms",
            "ratio", "p99_ratio")
    lines = [f"{head[0]:>22} " + " ".join(f"{h:>11}" for h in head[1:])]
    for r in rows:
        lines.append(f"{r['payload']:>22} {r['bytes']:>11d} " + " ".join(
            f"{r[h]:>11.3f}" for h in head[2:]))
    return "\n".join(lines)


def main(json_path: str | None = None) -> int:
    rows = run()
    print(f"round trip over Zenoh between two processes on 127.0.0.1, one message in flight, "
          f"{BLOCKS} x {ROUNDS} rounds per variant (alternating blocks)")
    print(format_table(rows))
    print("bare: zenoh put / subscriber echo of the same bytes, no parsing; ours: HeaderStamper "
          "+ codec.encode (validation) + Publisher.put, ZenohNode.subscribe (Decoder: parse + "
          f"validation) on both sides; ratio = ours/bare p50; {os.cpu_count()} CPUs, shared")
    for r in rows:
        verdict = "met" if r["ratio"] <= TARGET_RATIO else "NOT met"
        print(f"target ratio <= {TARGET_RATIO} for {r['payload']}: p50 {r['ratio']:.2f}x "
              f"({verdict}), p99 {r['p99_ratio']:.2f}x")
    write_rows(json_path, rows)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--pong", action="store_true", required=True,
                        help="run the echo process (the benchmark starts it)")
    parser.parse_args()
    sys.exit(pong_main())
