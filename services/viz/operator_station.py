"""The viz service's operator side: FoxgloveOperator (operator_gateway.py) on foxglove-sdk and
the bus.

With ``[viz] operator = true`` the WebSocket server advertises the Services and ClientPublish
capabilities: a service per vehicle action (``/V/vehicle/arm``, ``takeoff``, ``engage``,
``hold``, ``land``, ``disarm``) and ``/V/operator/take_control`` and ``release_control``, JSON
requests and responses with their JSON Schemas; the Teleop panel's channel is taken as the
pilot's input. Confirmed actions are published as VehicleCommand on
``operator/vehicle-command`` (the path of the console and of `activeteleop vehicle`), and the
seat's input as OperatorInput on ``operator/input`` at ``input_hz`` with header.source
``viz``, which the master takes with ``operator = "foxglove"`` (never together with another
input source). The SDK calls the listener and the service handlers on its own threads; one
lock guards the seat.
"""

from __future__ import annotations

import json
import logging
import threading
import time

import foxglove
from foxglove.websocket import (
    Client,
    ClientChannel,
    MessageSchema,
    ServiceRequest,
    ServiceSchema,
)

from activeteleop.protocol import messages
from activeteleop.services.console.seat import ACTIONS
from activeteleop.services.runtime.zenoh_node import ZenohNode, now_ns
from activeteleop.services.viz.operator_gateway import (
    CONTROL_SERVICES,
    REQUEST_SCHEMA,
    RESPONSE_SCHEMA,
    FoxgloveOperator,
    ServiceAnswer,
)

_log = logging.getLogger(__name__)


def _json_schema(title: str, schema: dict) -> MessageSchema:
    return MessageSchema(encoding="json", schema=foxglove.Schema(
        name=title, encoding="jsonschema", data=json.dumps(schema).encode()))


class OperatorStation:
    """The seat of the Foxglove clients between the SDK's threads and the bus."""

    def __init__(self, zn: ZenohNode, *, idle_release_s: float = 30.0,
                 takeoff_altitude_m: float = 0.0, clock=time.monotonic) -> None:
        self.zn = zn
        self.gateway = FoxgloveOperator(idle_release_s=idle_release_s)
        self.takeoff_altitude_m = float(takeoff_altitude_m)
        self.clock = clock
        self.lock = threading.Lock()
        self.input_pub = zn.publisher("input", service="operator")
        self.command_pub = zn.publisher("vehicle-command", service="operator")

    # ---- services --------------------------------------------------------------------------

    def services(self) -> list[foxglove.Service]:
        request = _json_schema(REQUEST_SCHEMA["title"], REQUEST_SCHEMA)
        response = _json_schema(RESPONSE_SCHEMA["title"], RESPONSE_SCHEMA)
        v = self.zn.vehicle
        out = [foxglove.Service(f"/{v}/vehicle/{action}", schema=ServiceSchema(
            "activeteleop.VehicleAction", request=request, response=response),
            handler=lambda req, action=action: self._on_action(req, action))
            for action in ACTIONS]
        out += [foxglove.Service(f"/{v}/operator/{name}", schema=ServiceSchema(
            "activeteleop.PilotSeat", response=response),
            handler=lambda req, name=name: self._on_control(req, name))
            for name in CONTROL_SERVICES]
        return out

    def _on_action(self, req: ServiceRequest, action: str) -> bytes:
        with self.lock:
            answer = self.gateway.call(req.client_id, action, req.payload, self.clock())
        if answer.action is not None:
            self.send_action(answer.action, req.client_id)
        return answer.payload()

    def _on_control(self, req: ServiceRequest, name: str) -> bytes:
        with self.lock:
            answer: ServiceAnswer = self.gateway.control(req.client_id, name, self.clock())
        _log.info("foxglove client %d: %s -> %s", req.client_id, name,
                  answer.response["status"])
        return answer.payload()

    def send_action(self, action: str, client_id: int) -> None:
        altitude = self.takeoff_altitude_m if action == "takeoff" else 0.0
        self.command_pub.put(messages.vehicle_command(
            self.command_pub.header(now_ns()), messages.VEHICLE_ACTIONS[action], altitude))
        _log.info("vehicle command %s from Foxglove client %d", action, client_id)

    # ---- the Teleop panel (ServerListener callbacks) ---------------------------------------

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        with self.lock:
            taken = self.gateway.advertise(client.id, channel.id, channel.topic,
                                           channel.schema_name, channel.encoding, self.clock())
        _log.info("foxglove client %d advertises %s (%s, %s): %s", client.id, channel.topic,
                  channel.schema_name, channel.encoding,
                  "the pilot's input" if taken else "not an input, ignored")

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        with self.lock:
            self.gateway.unadvertise(client.id, client_channel_id)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        with self.lock:
            self.gateway.teleop(client.id, client_channel_id, data, self.clock())

    # ---- the bus ---------------------------------------------------------------------------

    def publish_input(self) -> None:
        with self.lock:
            inp = self.gateway.current_input(self.clock())
        self.input_pub.put(messages.operator_input(
            self.input_pub.header(now_ns()), inp.deflection, inp.deadman, inp.pilot,
            inp.device))
