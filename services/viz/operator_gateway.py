"""Foxglove as an operator station: vehicle services and the Teleop panel, through the same
pilot's seat as the operator console (services/console/seat.py; pure logic, times in seconds).

The viz service (service.py) feeds this with what foxglove-sdk's WebSocket server hands it;
each Foxglove client (``foxglove-<client id>``) is a page of the seat:

- **One pilot.** The first client that calls a service or publishes takes the seat; every
  other one is refused until the pilot gives the seat up (the ``release_control`` service) or
  goes idle for ``idle_release_s`` (the SDK does not say when a client disconnects, so a
  silent pilot lapses), and then asks (``take_control``).
- **Vehicle services, two steps**, as in the console: a call of ``/V/vehicle/<action>`` with an
  empty request (``{}``) answers ``{"status": "confirm", "token": N, "expires_in_s": 10,
  "text": "Arm the motors?"}``; calling it again with ``{"confirm": N}`` within
  ``confirm_timeout_s`` sends the action (``{"status": "sent"}``). An expired, foreign or
  replayed token, a viewer's call or a malformed request answers ``{"status": "refused",
  "text": ...}`` and sends nothing.
- **Teleop panel** (geometry_msgs/Twist in JSON, published by the client): the velocity in the
  flight plane, ``linear.x`` north and ``linear.y`` west (ROS's forward and left), with the
  panel's default left/right buttons (``angular.z``) also west; the deflection (east, north) is
  clipped to the unit disc. Holding a button is the dead-man: an input older than the seat's
  ``input_timeout_s`` (200 ms, the console's) is released, as is the pilot's input at once
  when its channel is unadvertised. The panel publishes only while a button is held, at its
  "publish rate", which must be above 1 / input_timeout_s (10 Hz or more) for a steady
  command. Malformed messages are counted and dropped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from activeteleop.services.console.seat import ACTIONS, CONFIRM_TEXT, PilotInput, PilotSeat

TELEOP_SCHEMA = "geometry_msgs/Twist"
TELEOP_DEVICE = "foxglove-teleop"
CONTROL_SERVICES = ("take_control", "release_control")

REQUEST_SCHEMA = {
    "type": "object",
    "title": "activeteleop.VehicleActionRequest",
    "properties": {"confirm": {"type": "integer", "description": "the token of the first call; "
                               "leave out to ask for one"}},
}
RESPONSE_SCHEMA = {
    "type": "object",
    "title": "activeteleop.VehicleActionResponse",
    "properties": {"status": {"type": "string", "enum": ["confirm", "sent", "refused", "pilot",
                                                         "viewer"]},
                   "token": {"type": "integer"}, "expires_in_s": {"type": "number"},
                   "text": {"type": "string"}},
}


@dataclass(frozen=True)
class ServiceAnswer:
    """The response to a service call, and the vehicle action to send (None: nothing)."""

    response: dict
    action: str | None = None

    def payload(self) -> bytes:
        return json.dumps(self.response).encode()


def _refused(text: str) -> ServiceAnswer:
    return ServiceAnswer({"status": "refused", "text": text})


def teleop_deflection(twist: dict) -> np.ndarray:
    """(east, north) of a geometry_msgs/Twist in JSON (module doc), before clipping;
    ValueError/TypeError/KeyError if malformed."""
    linear = twist.get("linear") or {}
    angular = twist.get("angular") or {}
    north = float(linear.get("x", 0.0))
    west = float(linear.get("y", 0.0)) + float(angular.get("z", 0.0))
    u = np.array([-west, north])
    if not np.all(np.isfinite(u)):
        raise ValueError("a non-finite velocity")
    return u


class FoxgloveOperator:
    """The seat of the Foxglove clients (see the module doc)."""

    def __init__(self, seat: PilotSeat | None = None, idle_release_s: float = 30.0) -> None:
        self.seat = PilotSeat() if seat is None else seat
        self.idle_release_s = float(idle_release_s)
        self.malformed = 0          # requests and teleop messages that did not parse
        self.teleop_channels: dict[tuple[int, int], str] = {}   # (client, channel) -> topic
        self._last_seen: dict[str, float] = {}

    @staticmethod
    def client_name(client_id: int) -> str:
        return f"foxglove-{int(client_id)}"

    def _touch(self, client_id: int, t: float) -> str:
        self._lapse_idle_pilot(t)
        client = self.client_name(client_id)
        self._last_seen[client] = t
        self.seat.connect(client)
        return client

    def _lapse_idle_pilot(self, t: float) -> None:
        pilot = self.seat.pilot
        if pilot is not None and t - self._last_seen.get(pilot, t) > self.idle_release_s:
            self.seat.disconnect(pilot)
            self._last_seen.pop(pilot, None)

    # ---- services --------------------------------------------------------------------------

    def call(self, client_id: int, action: str, payload: bytes, t: float) -> ServiceAnswer:
        """A call of the service of a vehicle action (module doc)."""
        client = self._touch(client_id, t)
        if action not in ACTIONS:
            return _refused(f"unknown action {action!r}")
        try:
            request = json.loads(payload) if payload.strip() else {}
            if not isinstance(request, dict):
                raise TypeError("not an object")
            token = request.get("confirm")
            if token is not None and (isinstance(token, bool) or not isinstance(token, int)):
                raise TypeError("confirm must be an integer")
        except (ValueError, TypeError) as exc:
            self.malformed += 1
            return _refused(f"malformed request ({exc}); send {{}} or {{\"confirm\": TOKEN}}")
        if client != self.seat.pilot:
            return _refused(f"only the pilot commands the vehicle (pilot: {self.seat.pilot}); "
                            "call take_control when the seat is free")
        if token is None:
            token = self.seat.ask(client, action, t)
            return ServiceAnswer({"status": "confirm", "token": token,
                                  "expires_in_s": self.seat.confirm_timeout_s,
                                  "text": f"{CONFIRM_TEXT[action]} Call again with "
                                          f"{{\"confirm\": {token}}}."})
        confirmed = self.seat.confirm(client, token, t)
        if confirmed != action:
            return _refused("confirmation expired, already used or not for this action")
        return ServiceAnswer({"status": "sent", "text": f"{action} sent"}, action)

    def control(self, client_id: int, name: str, t: float) -> ServiceAnswer:
        """take_control (the seat if it is free) or release_control (give it up)."""
        client = self._touch(client_id, t)
        if name == "take_control":
            self.seat.request_control(client)
        elif name == "release_control":
            self.seat.give_up(client)
        else:
            return _refused(f"unknown service {name!r}")
        role = self.seat.role(client)
        return ServiceAnswer({"status": role, "text": f"you are the {role}; pilot: "
                                                      f"{self.seat.pilot}"})

    # ---- the Teleop panel ------------------------------------------------------------------

    def advertise(self, client_id: int, channel_id: int, topic: str, schema_name: str,
                  encoding: str, t: float) -> bool:
        """A client channel: taken (True) if it is a JSON geometry_msgs/Twist."""
        if encoding != "json" or schema_name.removeprefix("geometry_msgs/msg/").removeprefix(
                "geometry_msgs/") != "Twist":
            return False
        self._touch(client_id, t)
        self.teleop_channels[(int(client_id), int(channel_id))] = topic
        return True

    def unadvertise(self, client_id: int, channel_id: int) -> None:
        """The channel is gone (the panel closed, the client left): its input released."""
        if self.teleop_channels.pop((int(client_id), int(channel_id)), None) is not None:
            self.seat.page_hidden(self.client_name(client_id))

    def teleop(self, client_id: int, channel_id: int, data: bytes, t: float) -> bool:
        """One Teleop message; True if it became the pilot's input."""
        if (int(client_id), int(channel_id)) not in self.teleop_channels:
            return False
        client = self._touch(client_id, t)
        try:
            twist = json.loads(data)
            if not isinstance(twist, dict):
                raise TypeError("not an object")
            u = teleop_deflection(twist)
        except (ValueError, TypeError, AttributeError):
            self.malformed += 1
            return False
        return self.seat.set_input(client, t, u, True, TELEOP_DEVICE)

    def current_input(self, t: float) -> PilotInput:
        """The input to publish at t (zero unless the pilot's last Teleop message is fresh)."""
        self._lapse_idle_pilot(t)
        return self.seat.current_input(t)
