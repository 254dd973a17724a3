"""The pilot's seat of the operator console: one pilot at a time, explicit handover, the
dead-man, and confirmed vehicle actions (pure logic; the server feeds it, times in seconds).

- The first page to connect takes the seat; every other page is a viewer. A viewer asks for
  control; the pilot hands it over (or the viewer takes a seat nobody holds). A pilot can
  also give the seat up.
- Only the pilot's input counts. It is zero when the pilot released the dead-man, when the
  last input is older than `input_timeout_s` (the page stopped sending: hidden, frozen, lost),
  and at once when the pilot's page is hidden or its socket closes.
- A vehicle action is two steps: the pilot asks, the seat answers with a token, the pilot
  confirms with the token within `confirm_timeout_s`. An unconfirmed, expired, foreign or
  replayed token does nothing.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from activeteleop.protocol import messages
from activeteleop.services.operator.virtual_master import unit_disc

#: The actions the console offers.
ACTIONS = tuple(messages.VEHICLE_ACTIONS)
#: The question each action's confirmation asks.
CONFIRM_TEXT = {
    "arm": "Arm the motors?", "disarm": "Disarm the motors?",
    "takeoff": "Take off to the flight height?", "engage": "Hand the vehicle to the master "
    "(offboard velocity control)?", "hold": "Hold position?", "land": "Land where it is?",
}


@dataclass(frozen=True)
class PilotInput:
    """What the master is sent: east, north in the unit disc, and the dead-man."""

    deflection: np.ndarray
    deadman: bool
    pilot: str
    device: str


@dataclass
class _Pending:
    client: str
    action: str
    expires: float


@dataclass
class PilotSeat:
    """Who holds the seat, their last input, and the actions awaiting confirmation."""

    input_timeout_s: float = 0.2
    confirm_timeout_s: float = 10.0
    pilot: str | None = None
    clients: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    refused_inputs: int = 0

    def __post_init__(self) -> None:
        self._held: tuple[PilotInput, float] | None = None   # the input, its time
        self._pending: dict[int, _Pending] = {}
        self._tokens = itertools.count()

    # ---- clients and the seat --------------------------------------------------------------

    def connect(self, client: str) -> str:
        """A page connected; its role, "pilot" or "viewer"."""
        if client not in self.clients:
            self.clients.append(client)
        if self.pilot is None:
            self._seat(client)
        return self.role(client)

    def disconnect(self, client: str) -> None:
        """A page closed or lost its socket: a pilot's input is zero at once, the seat free."""
        if client in self.clients:
            self.clients.remove(client)
        if client in self.requests:
            self.requests.remove(client)
        if client == self.pilot:
            self._release_input()
            self.pilot = None
            self._pending.clear()

    def role(self, client: str) -> str:
        return "pilot" if client == self.pilot else "viewer"

    def request_control(self, client: str) -> bool:
        """A viewer asks for the seat: taken at once when free (True), else queued for the
        pilot to hand over (False)."""
        if client not in self.clients or client == self.pilot:
            return client == self.pilot
        if self.pilot is None:
            self._seat(client)
            return True
        if client not in self.requests:
            self.requests.append(client)
        return False

    def hand_over(self, pilot: str, to: str) -> bool:
        """The pilot gives the seat to a connected viewer that asked for it."""
        if pilot != self.pilot or to not in self.requests or to not in self.clients:
            return False
        self._seat(to)
        return True

    def give_up(self, client: str) -> bool:
        """The pilot leaves the seat (free for the next request)."""
        if client != self.pilot:
            return False
        self._release_input()
        self.pilot = None
        return True

    def _seat(self, client: str) -> None:
        self._release_input()
        self.pilot = client
        if client in self.requests:
            self.requests.remove(client)
        self._pending.clear()

    # ---- input -----------------------------------------------------------------------------

    def set_input(self, client: str, t: float, deflection, deadman: bool, device: str) -> bool:
        """The page's input at time t; refused (False, counted) unless it is the pilot's and
        finite."""
        u = np.asarray(deflection)
        if client != self.pilot or u.shape != (2,) or not np.all(np.isfinite(u)):
            self.refused_inputs += 1
            return False
        self._held = None
        if deadman:
            self._held = (PilotInput(unit_disc(u), True, client, str(device)[:32]), t)
        return True

    def page_hidden(self, client: str) -> None:
        """The pilot's page was hidden or lost focus: zero until it sends again."""
        if client == self.pilot:
            self._release_input()

    def _release_input(self) -> None:
        self._held = None

    def current_input(self, t: float) -> PilotInput:
        """The input to publish at t (zero unless a pilot holds the dead-man with an input no
        older than the time-out)."""
        if self._held is not None and t - self._held[1] <= self.input_timeout_s:
            return self._held[0]
        return PilotInput(np.zeros(2), False, self.pilot or "", "none")

    # ---- confirmed actions -----------------------------------------------------------------

    def ask(self, client: str, action: str, t: float) -> int | None:
        """The pilot asks for an action: its confirmation token, or None (not the pilot, or
        not an action)."""
        if client != self.pilot or action not in ACTIONS:
            return None
        token = next(self._tokens)
        self._pending[token] = _Pending(client, action, t + self.confirm_timeout_s)
        return token

    def confirm(self, client: str, token: int, t: float) -> str | None:
        """The action a valid token confirms (once), or None."""
        return self.confirm_verdict(client, token, t)[0]

    def confirm_verdict(self, client: str, token: int, t: float) -> tuple[str | None, str]:
        """(the action a valid token confirms, "") once, or (None, why it does not)."""
        pending = self._pending.pop(token, None)
        if pending is None:
            return None, "that confirmation was already used, cancelled or never asked for"
        if client != self.pilot or pending.client != client:
            return None, "only the pilot who asked confirms"
        if t > pending.expires:
            late = t - pending.expires
            return None, (f"the confirmation of {pending.action} came {late:.1f} s after its "
                          f"{self.confirm_timeout_s:g} s ran out: ask again")
        return pending.action, ""
