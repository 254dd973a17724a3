"""Probes of a two-host deployment, run inside a host's network namespace by `demo netns` and
its tests: a listener that logs what a host receives, and a rogue that tries to fly, arm and
read the vehicle.

    python -m activeteleop.tools.hosts.probe listen --role vehicle --pki DIR --router EP \
        --key master/command --key uav-sim/state --seconds 30 --out vehicle.jsonl
    python -m activeteleop.tools.hosts.probe rogue --kind vision --pki DIR --connect EP \
        --seconds 10

`listen` writes one JSON line per sample: receive time (ns, CLOCK_REALTIME, the same on both
hosts of one machine), key, the header's stamp, source and sequence, and the numbers that the
analysis needs (the UAV's velocity, a command's v_s, a force). `rogue` prints one JSON object:
whether its session opened, what it sent, and what it received of the vehicle's keys.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
import time
from pathlib import Path

import zenoh

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import clock_sync, host_router, zenoh_config

VEHICLE = "uav1"
ROGUE_KINDS = ("plain", "no-certificate", "other-ca", "vision", "ground-local")
READ_TARGETS = (("uav-sim", "camera/image"), ("master", "command"), ("uav-sim", "state"))


def _numbers(msg) -> dict:
    if isinstance(msg, pb.UavState):
        return {"v": [msg.velocity_mps.x, msg.velocity_mps.y], "z": msg.position_m.z,
                "hover": msg.mode == pb.FLIGHT_MODE_HOVER}
    if isinstance(msg, pb.VehicleStatus):
        return {"connected": msg.connected, "armed": msg.armed, "mode": msg.mode,
                "event": msg.event}
    if isinstance(msg, pb.VelocityCommand):
        return {"v": [msg.v_s_mps.x, msg.v_s_mps.y]}
    if isinstance(msg, pb.AssistiveForce):
        return {"f": [msg.f_a_n.x, msg.f_a_n.y]}
    if isinstance(msg, pb.MasterState):
        return {"f_m": list(msg.f_m)[:2], "fresh": msg.force_fresh}
    if isinstance(msg, pb.CameraJpeg):
        return {"bytes": len(msg.image.data)}
    if isinstance(msg, pb.VehicleCommand):
        return {"action": int(msg.action)}
    return {}


def open_when_up(config: zenoh.Config, timeout_s: float) -> zenoh.Session:
    """zenoh.open, retried while the host's router is not up yet."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def listen(args: argparse.Namespace) -> int:
    session = open_when_up(host_router.config(
        host_router.client_settings(args.role, args.pki, args.router)), 30.0)
    out = open(args.out, "w", encoding="utf-8")  # noqa: SIM115
    lock = threading.Lock()
    subs = []
    for short in args.key:
        service, _, topic = short.partition("/")
        key = keys.key(args.vehicle, service, topic)
        decoder = codec.decoder_for_key(key)

        def on_sample(sample, key=key, decoder=decoder) -> None:
            t = time.time_ns()
            msg = decoder(sample.payload, key=key)
            if msg is None:
                return
            line = {"t": t, "key": key.split("/", 3)[3], "stamp": msg.header.stamp_ns,
                    "source": msg.header.source, **_numbers(msg)}
            with lock:
                out.write(json.dumps(line) + "\n")
        subs.append(session.declare_subscriber(key, on_sample))
    other = "vehicle" if args.role == "ground" else "ground"
    watch = clock_sync.ClockWatch(session, other)
    print("listening", flush=True)
    try:
        time.sleep(args.seconds)
    except KeyboardInterrupt:
        pass
    finally:
        watch.close()
        for sub in subs:
            sub.undeclare()
        best = watch.offset.best(time.monotonic())
        clock = {"t": time.time_ns(), "key": "clock", "stamp": 0, "source": other,
                 "answers": watch.answers,
                 "offset_ms": None if best is None else round(best.offset_ns * 1e-6, 3),
                 "round_trip_ms": None if best is None else round(best.round_trip_ns * 1e-6, 3)}
        session.close()
        with lock:
            out.write(json.dumps(clock) + "\n")
            out.close()
    return 0


def rogue_config(kind: str, pki: Path, connect: str) -> zenoh.Config:
    """A rogue's session: `plain`, a TCP peer at a TLS port; `no-certificate`, TLS without a
    client certificate; `other-ca`, a ground certificate of another CA (pki/../other-ca);
    `vision`, a valid certificate of a role the table does not know; `ground-local`, the
    ground's valid certificate used on the vehicle's own router (a stolen key: allowed what
    the ground may do, nothing more)."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("client"))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    if kind == "plain":
        c.insert_json5("connect/endpoints", json.dumps([connect.replace("tls/", "tcp/", 1)]))
        return c
    c.insert_json5("connect/endpoints", json.dumps([connect]))
    if kind == "no-certificate":
        c.insert_json5("transport/link/tls", json.dumps(
            {"root_ca_certificate": str(pki / "ca.pem"), "verify_name_on_connect": False}))
        return c
    folder, role = {"other-ca": (pki.parent / "other-ca", "ground"), "vision": (pki, "vision"),
                    "ground-local": (pki, "ground")}[kind]
    tls = zenoh_config.mutual_tls(folder, role)
    tls["root_ca_certificate"] = str(pki / "ca.pem")      # it trusts the real CA's routers
    c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


def rogue(args: argparse.Namespace) -> int:
    result: dict = {"kind": args.kind, "connect": args.connect, "opened": False, "sent": 0,
                    "received": {}}
    try:
        session = zenoh.open(rogue_config(args.kind, Path(args.pki), args.connect))
    except Exception as exc:  # zenoh's ZError: the router refused us
        result["error"] = str(exc).splitlines()[0][:200]
        print(json.dumps(result), flush=True)
        return 0
    result["opened"] = True
    counts = {f"{s}/{t}": 0 for s, t in READ_TARGETS}
    lock = threading.Lock()

    def counter(name: str):
        def on_sample(sample) -> None:
            with lock:
                counts[name] += 1
        return on_sample
    subs = [session.declare_subscriber(keys.key(VEHICLE, s, t), counter(f"{s}/{t}"))
            for s, t in READ_TARGETS]
    stamper = codec.HeaderStamper(f"rogue-{args.name or args.kind}")
    command_key = keys.key(VEHICLE, "master", "command")
    arm_key = keys.key(VEHICLE, "operator", "vehicle-command")
    deadline = time.monotonic() + args.seconds
    try:
        while time.monotonic() < deadline:
            now = time.time_ns()
            cmd = messages.velocity_command(stamper.header(now), [3.0, 0.0])
            session.put(command_key, codec.encode(cmd),
                        encoding=codec.encoding(pb.VelocityCommand))
            arm = messages.vehicle_command(stamper.header(now), pb.VEHICLE_ACTION_ARM)
            session.put(arm_key, codec.encode(arm), encoding=codec.encoding(pb.VehicleCommand))
            result["sent"] += 2
            time.sleep(0.05)
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
    with lock:
        result["received"] = {k: v for k, v in counts.items() if k != "master/command"}
    print(json.dumps(result), flush=True)
    return 0


PING_KEY = "activeteleop/bench/ping"
PONG_KEY = "activeteleop/bench/pong"


def _bench_config(mode: str, pki: Path, role: str, listen=(), connect=()) -> zenoh.Config:
    c = zenoh.Config()
    for path, value in (("mode", mode), ("scouting/multicast/enabled", False),
                        ("scouting/gossip/enabled", False),
                        ("transport/shared_memory/enabled", False),
                        ("listen/endpoints", list(listen)), ("connect/endpoints", list(connect)),
                        ("transport/link/tls", zenoh_config.mutual_tls(pki, role))):
        c.insert_json5(path, json.dumps(value))
    return c


def echo(args: argparse.Namespace) -> int:
    """Answer every ping with its payload, on a TCP and a mutual-TLS listener."""
    session = zenoh.open(_bench_config("peer", Path(args.pki), "vehicle", listen=args.listen))
    def on_ping(sample) -> None:          # ping/<n> -> pong/<n>: each pinger hears its own
        n = str(sample.key_expr).rsplit("/", 1)[1]
        session.put(f"{PONG_KEY}/{n}", sample.payload, express=True)
    sub = session.declare_subscriber(f"{PING_KEY}/*", on_ping)
    print("echoing", flush=True)
    with contextlib.suppress(KeyboardInterrupt):
        time.sleep(args.seconds)
    sub.undeclare()
    session.close()
    return 0


def ping(args: argparse.Namespace) -> int:
    """Round trips to the echo over each endpoint in turn, blocks of --count, --rounds
    times (ABAB: both see the same machine); prints {endpoint: [ms, ...]} as JSON."""
    sessions = {}
    for endpoint in args.connect:
        sessions[endpoint] = open_when_up(
            _bench_config("client", Path(args.pki), "ground", connect=[endpoint]), 20.0)
    got = threading.Event()
    results: dict[str, list[float]] = {e: [] for e in args.connect}
    payload = b"\0" * args.size
    try:
        for n, session in enumerate(sessions.values()):
            session.declare_subscriber(f"{PONG_KEY}/{n}", lambda s: got.set())
        time.sleep(0.5)
        for _ in range(args.rounds):
            for n, (endpoint, session) in enumerate(sessions.items()):
                pub = session.declare_publisher(f"{PING_KEY}/{n}", express=True)
                for _ in range(args.count):
                    got.clear()
                    t0 = time.perf_counter_ns()
                    pub.put(payload)
                    if got.wait(1.0):
                        results[endpoint].append((time.perf_counter_ns() - t0) * 1e-6)
                    time.sleep(0.002)
                pub.undeclare()
    finally:
        for session in sessions.values():
            session.close()
    print(json.dumps(results), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="netns_probe", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    lp = sub.add_parser("listen")
    lp.add_argument("--role", required=True)
    lp.add_argument("--pki", required=True)
    lp.add_argument("--router", default=f"tls/{host_router.LOCAL_HOST}:7448")
    lp.add_argument("--key", action="append", required=True)
    lp.add_argument("--vehicle", default=VEHICLE, help="the vehicle id of the keys")
    lp.add_argument("--seconds", type=float, default=30.0)
    lp.add_argument("--out", required=True)
    rp = sub.add_parser("rogue")
    rp.add_argument("--kind", choices=ROGUE_KINDS, required=True)
    rp.add_argument("--pki", required=True)
    rp.add_argument("--connect", required=True)
    rp.add_argument("--seconds", type=float, default=5.0)
    rp.add_argument("--name", default="", help="the source in its headers: rogue-NAME "
                    "(default: the kind)")
    ep = sub.add_parser("echo")
    ep.add_argument("--pki", required=True)
    ep.add_argument("--listen", action="append", required=True)
    ep.add_argument("--seconds", type=float, default=60.0)
    pp = sub.add_parser("ping")
    pp.add_argument("--pki", required=True)
    pp.add_argument("--connect", action="append", required=True)
    pp.add_argument("--count", type=int, default=200)
    pp.add_argument("--rounds", type=int, default=3)
    pp.add_argument("--size", type=int, default=64)
    args = p.parse_args(argv)
    return {"listen": listen, "rogue": rogue, "echo": echo, "ping": ping}[args.what](args)


if __name__ == "__main__":
    sys.exit(main())
