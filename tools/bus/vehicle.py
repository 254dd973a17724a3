"""`activeteleop vehicle ACTION`: an explicit operator command to the MAVLink bridge.

Publishes one VehicleCommand on ``<vehicle>/operator/vehicle-command`` (the vehicle id and the
Zenoh endpoint from the environment, as for every service: ``ACTIVETELEOP_VEHICLE``,
``ACTIVETELEOP_ZENOH_CONNECT=tcp/127.0.0.1:PORT`` with the port the launcher prints), then
prints every event of the bridge's VehicleStatus for ``--wait`` seconds: the COMMAND_ACK, the
mode change, or why nothing happened. Exit code 0 once sent (and a status seen), 1 if no
bridge answered.
"""

from __future__ import annotations

import sys
import threading
import time

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import zenoh_node

ACTIONS = messages.VEHICLE_ACTIONS


def send(session, vehicle: str, action: str, altitude_m: float = 0.0, wait_s: float = 3.0,
         out=print) -> int:
    """Send one action through an open session; print the bridge's answers for wait_s."""
    statuses: list[pb.VehicleStatus] = []
    seen = threading.Event()
    decoder = codec.Decoder(pb.VehicleStatus)
    status_key = keys.key(vehicle, "mavlink-bridge", "vehicle")

    def on_status(sample) -> None:
        msg = decoder(sample.payload, key=status_key)
        if msg is not None:
            statuses.append(msg)
            seen.set()

    sub = session.declare_subscriber(status_key, on_status)
    try:
        seen.wait(min(wait_s, 2.0))          # a bridge publishes at 2 Hz: see it first
        key = keys.key(vehicle, "operator", "vehicle-command")
        stamper = codec.HeaderStamper("operator")
        msg = messages.vehicle_command(stamper.header(zenoh_node.now_ns()), ACTIONS[action],
                                       altitude_m)
        session.put(key, codec.encode(msg), encoding=codec.encoding(pb.VehicleCommand))
        out(f"sent {action}" + (f" ({altitude_m:g} m)" if action == "takeoff" else ""))
        start = len(statuses)
        deadline = time.monotonic() + wait_s
        last_event = ""
        while time.monotonic() < deadline:
            time.sleep(0.05)
            for st in statuses[start:]:
                if st.event != last_event:
                    last_event = st.event
                    out(f"  vehicle: {st.autopilot or '?'} {'armed' if st.armed else 'disarmed'}"
                        f" {st.mode or '?'}: {st.event}")
            start = len(statuses)
    finally:
        sub.undeclare()
    if not statuses:
        out(f"no VehicleStatus on {status_key}: is a mavlink-bridge running on this bus?")
        return 1
    return 0


def main(args) -> int:
    from activeteleop.tools.bus.topic import joined_session, vehicle_id

    try:
        vehicle = vehicle_id()
    except ValueError as exc:
        print(f"activeteleop vehicle: {exc}", file=sys.stderr)
        return 2
    session, code = joined_session("vehicle")
    if session is None:
        return code
    try:
        return send(session, vehicle, args.action, args.altitude, args.wait)
    finally:
        session.close()
