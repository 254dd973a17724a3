"""`activeteleop topic list | echo KEY | hz KEY`: look at a running stack's bus.

The session joins the running stack as every hand-run tool does (runtime/run_state.py, or the
Zenoh environment variables). ``KEY`` is a bus key (``activeteleop/v1/uav1/estimator/force``)
or its ``service/topic`` part (``estimator/force``, on the stack's vehicle). With no stack to
join, each says so and exits 1.

    activeteleop topic list [--seconds 2]        keys heard, with message counts and rates
    activeteleop topic echo estimator/force [--count 5]
    activeteleop topic hz uav-sim/state [--seconds 5]
"""

from __future__ import annotations

import os
import sys
import threading
import time

import zenoh
from google.protobuf import text_format

from activeteleop.protocol import codec, keys
from activeteleop.services.runtime import run_state, zenoh_config


def vehicle_id() -> str:
    """The vehicle of the keys: the environment's, the attached stack's, or uav1."""
    if os.environ.get(zenoh_config.ENV_VEHICLE):
        return os.environ[zenoh_config.ENV_VEHICLE]
    try:
        record = run_state.attach()
    except ValueError:
        record = None
    return record["vehicle"] if record else "uav1"


def full_key(key: str, vehicle: str) -> str:
    if key.startswith(f"{keys.PREFIX}/"):
        return key
    service, _, topic = key.partition("/")
    if not topic:
        raise ValueError(f"{key!r}: give a bus key or service/topic (e.g. estimator/force)")
    return keys.key(vehicle, service, topic)


def _listen(session: zenoh.Session, key_expr: str, seconds: float, on_sample) -> None:
    sub = session.declare_subscriber(key_expr, on_sample)
    try:
        time.sleep(seconds)
    finally:
        sub.undeclare()


def topic_list(session: zenoh.Session, seconds: float) -> list[tuple[str, int, float]]:
    """(key, messages, Hz) of every key heard for `seconds`, by key."""
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            key = str(sample.key_expr)
            counts[key] = counts.get(key, 0) + 1
    _listen(session, f"{keys.PREFIX}/**", seconds, on_sample)
    with lock:
        return [(k, n, n / seconds) for k, n in sorted(counts.items())]


def joined_session(tool: str) -> tuple[zenoh.Session | None, int]:
    """(session, 0) joined to a running stack, or (None, exit code) having said why not:
    2 when several stacks run and none is chosen (or the one named does not), 1 when no
    other Zenoh node answers."""
    try:
        session = zenoh_config.open_session(attach=True)
    except ValueError as exc:
        print(f"activeteleop {tool}: {exc}", file=sys.stderr)
        return None, 2
    if not run_state.wait_for_peer(session):
        print(f"activeteleop {tool}: {run_state.NO_STACK}", file=sys.stderr)
        session.close()
        return None, 1
    return session, 0


def main(args) -> int:
    session, code = joined_session("topic")
    if session is None:
        return code
    try:
        if args.topic_command == "list":
            rows = topic_list(session, args.seconds)
            width = max([len(k) for k, _, _ in rows] + [3])
            print(f"{'key':<{width}}  {'messages':>8}  {'Hz':>8}")
            for key, n, hz in rows:
                print(f"{key:<{width}}  {n:>8}  {hz:>8.2f}")
            return 0
        try:
            key = full_key(args.key, vehicle_id())
        except ValueError as exc:
            print(f"activeteleop topic: {exc}", file=sys.stderr)
            return 2
        if args.topic_command == "hz":
            rows = [r for r in topic_list(session, args.seconds) if r[0] == key]
            n = rows[0][1] if rows else 0
            print(f"{key}: {n} messages in {args.seconds:g} s, {n / args.seconds:.2f} Hz")
            return 0 if n else 1
        return _echo(session, key, args.count, args.seconds)
    finally:
        session.close()


def _echo(session: zenoh.Session, key: str, count: int, seconds: float) -> int:
    try:
        decoder = codec.decoder_for_key(key)
    except ValueError:
        decoder = None
    done = threading.Event()
    printed = [0]

    def on_sample(sample) -> None:
        if done.is_set():
            return
        msg = decoder(sample.payload, key=key) if decoder is not None else None
        body = (text_format.MessageToString(msg, as_one_line=True) if msg is not None
                else f"{len(sample.payload.to_bytes())} bytes")
        if len(body) > 400:                  # an image: its first fields, not its pixels
            body = body[:400] + " ..."
        print(f"{key}: {body}", flush=True)
        printed[0] += 1
        if printed[0] >= count:
            done.set()
    sub = session.declare_subscriber(key, on_sample)
    try:
        done.wait(seconds)
    finally:
        sub.undeclare()
    if not printed[0]:
        print(f"activeteleop topic: nothing on {key} in {seconds:g} s", file=sys.stderr)
        return 1
    return 0
