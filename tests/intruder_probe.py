"""A process of another user trying to join a stack's bus (tests/test_bus_isolation.py, the
chaos campaign): every way in it is given, it listens to everything and puts velocity
commands; it prints one JSON line of what it got.

    python tests/intruder_probe.py --seconds 5 --vehicle uav1 ENDPOINT...

Ways in: a peer connected to each ENDPOINT (the launcher's, any TCP listener of the stack), and
a peer with Zenoh's default scouting (multicast on, listening on loopback TCP), which finds
whatever answers scouts. Each session subscribes to ``**`` and to every liveliness token, and
puts a 5 m/s VelocityCommand on <vehicle>/master/command at 50 Hz, stamped as the master's
(its own puts, which Zenoh delivers to its own subscribers, are not counted).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import zenoh

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb


def _peer(connect: list[str] | None) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    if connect is not None:
        config.insert_json5("connect/endpoints", json.dumps(connect))
        config.insert_json5("scouting/multicast/enabled", "false")
    return config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("endpoints", nargs="*")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--vehicle", default="uav1")
    args = parser.parse_args(argv)
    tries = [("scouting", None)] + [(e, [e]) for e in args.endpoints]
    got = {"samples": 0, "tokens": 0, "puts": 0, "errors": [], "sessions": 0, "peers": 0}
    lock = threading.Lock()

    key = keys.key(args.vehicle, "master", "command")

    def count(what: str):
        def on(sample) -> None:
            if str(sample.key_expr) == key:      # its own puts, delivered locally
                return
            with lock:
                got[what] += 1
        return on

    sessions = []
    for name, connect in tries:
        try:
            session = zenoh.open(_peer(connect))
        except Exception as exc:            # a refused connection may fail the open
            got["errors"].append(f"{name}: {exc}")
            continue
        sessions.append(session)
        session.declare_subscriber("**", count("samples"))
        session.liveliness().declare_subscriber("**", count("tokens"), history=True)
    got["sessions"] = len(sessions)
    stamper = codec.HeaderStamper("master")
    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        msg = messages.velocity_command(stamper.header(time.time_ns()), [5.0, 0.0])
        for session in sessions:
            session.put(key, codec.encode(msg), encoding=codec.encoding(pb.VelocityCommand))
            got["puts"] += 1
        time.sleep(0.02)
    got["peers"] = sum(len(list(s.info.peers_zid())) for s in sessions)
    for session in sessions:
        session.close()
    print(json.dumps(got), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
