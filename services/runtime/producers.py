"""One producer per vehicle and role (issue 25; DESIGN.md "One source per vehicle").

Two halves, both without I/O here except `claim_producer`:

- **Claims.** Before a service publishes a key of the key table, it declares a liveliness
  token ``<key>/claim/<service>/<instance>/<started_ns>/<stack>/<host>`` (keys.claim_key) and
  then looks for the others' claims of the same key. If an older live claim of another instance
  is there (`conflicts`), it withdraws its own and refuses to run (ProducerConflictError: exit 2
  with one line naming the running producer). The claim is declared *before* the look, so of two
  producers that start together both see each other, and the older one (then the smaller
  instance) keeps the key. The instance a launcher's restart replaces
  (``ACTIVETELEOP_REPLACES``) does not count: its token can outlive it by a lease.
- **Source locks.** A consumer takes each key's samples from one producer only (`SourceLock`):
  the first (header.source, header.instance) it accepts; samples of any other are counted and
  dropped, as the MAVLink bridge drops a foreign sysid/compid. A new instance of the same
  source (a restart) is taken once the locked one has been silent for `switch_after_s`.

Keys whose policy (keys.source_policy) is ``per-source`` (the pilot's input: the master picks
the console, the gamepad or Foxglove by header.source) have one claim and one lock per source
name; ``any`` (operator vehicle commands, events of several tools) has neither.
"""

from __future__ import annotations

import re
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from activeteleop.protocol import keys

#: How long a locked producer must be silent before a new instance of it is taken (s).
SWITCH_AFTER_S = 1.0
#: How long a new producer waits for the bus's other peers before it looks for claims (s).
SETTLE_S = 0.25
SETTLE_MAX_S = 2.0
#: The liveliness query of the claims of a key (s).
QUERY_TIMEOUT_S = 0.3

_HOST_CHUNK = re.compile(r"[^A-Za-z0-9._-]")


def host_chunk(name: str | None = None) -> str:
    """This host's name as one key chunk (characters outside [A-Za-z0-9._-] made '_')."""
    return _HOST_CHUNK.sub("_", name if name is not None else socket.gethostname()) or "host"


@dataclass(frozen=True)
class Claim:
    """A producer's claim of one key (keys.claim_key's chunks)."""

    key: str
    service: str
    instance: str
    started_ns: int
    stack: str = "-"
    host: str = "-"

    def describe(self) -> str:
        stack = "no stack" if self.stack == "-" else f"stack {self.stack}"
        return f"{self.service} (host {self.host}, {stack}, instance {self.instance})"

    def token_key(self) -> str:
        return keys.claim_key(self.key, self.service, self.instance, self.started_ns,
                              self.stack, self.host)

    @classmethod
    def parse(cls, token_key: str) -> Claim:
        """The claim of a token's key; ValueError for another key."""
        key, service, instance, started_ns, stack, host = keys.parse_claim(token_key)
        return cls(key, service, instance, started_ns, stack, host)


def _older(a: Claim, b: Claim) -> bool:
    return (a.started_ns, a.instance) < (b.started_ns, b.instance)


def conflicts(mine: Claim, seen: Iterable[Claim], replaces: Iterable[str] = ()) -> list[Claim]:
    """The live claims that keep `mine` from producing its key: older claims of the same key
    by another instance (of the same service only, for a per-source key), not among the
    instances `mine` replaces."""
    _, service, topic = keys.parse(mine.key)
    per_source = keys.source_policy(service, topic) == keys.PER_SOURCE
    skip = set(replaces) | {mine.instance}
    return sorted((c for c in seen
                   if c.key == mine.key and c.instance not in skip
                   and (not per_source or c.service == mine.service) and _older(c, mine)),
                  key=lambda c: (c.started_ns, c.instance))


class ProducerConflictError(RuntimeError):
    """Another live producer holds a key this one would publish (the message names it)."""

    def __init__(self, mine: Claim, theirs: Claim) -> None:
        _, service, topic = keys.parse(mine.key)
        vehicle = keys.parse(mine.key)[0]
        super().__init__(
            f"{vehicle}'s {service}/{topic} is already produced by {theirs.describe()}: not "
            f"starting a second producer (one source per vehicle; stop that one first)")
        self.mine, self.theirs = mine, theirs


def settle(peer_count: Callable[[], int], settle_s: float = SETTLE_S,
           max_s: float = SETTLE_MAX_S, min_peers: int = 0, poll_s: float = 0.02,
           clock: Callable[[], float] = time.monotonic,
           sleep: Callable[[float], None] = time.sleep) -> int:
    """Wait until at least min_peers are connected and their number has not changed for
    settle_s (gossip is still connecting a newcomer to the mesh, and the peers' declarations
    follow each connection), at most max_s; the count."""
    start = last_change = clock()
    count = peer_count()
    while clock() - start < max_s and (count < min_peers or clock() - last_change < settle_s):
        sleep(poll_s)
        now = peer_count()
        if now != count:
            count, last_change = now, clock()
    return count


def claim_producer(session, mine: Claim, replaces: Iterable[str] = (),
                   timeout_s: float = QUERY_TIMEOUT_S):
    """Declare mine's token, then look for conflicts (module docstring): the token, or
    ProducerConflictError (the token withdrawn)."""
    token = session.liveliness().declare_token(mine.token_key())
    seen = []
    for reply in session.liveliness().get(keys.claims_of(mine.key), timeout=timeout_s):
        try:
            seen.append(Claim.parse(str(reply.ok.key_expr)))
        except (ValueError, AttributeError, TypeError):   # an error reply, a foreign token
            continue
    found = conflicts(mine, seen, replaces)
    if found:
        token.undeclare()
        raise ProducerConflictError(mine, found[0])
    return token


class SourceLock:
    """Which producer a consumer takes one key's samples from (module docstring). `admit`
    says, for each sample, None (take it) or why it is dropped. Thread-safe."""

    def __init__(self, policy: str = keys.ONE_SOURCE, switch_after_s: float = SWITCH_AFTER_S
                 ) -> None:
        if policy not in keys.SOURCE_POLICIES:
            raise ValueError(f"unknown source policy {policy!r}")
        self.policy = policy
        self.switch_after_s = switch_after_s
        self._held: dict[str, tuple[str, str, float]] = {}   # slot -> (source, instance, seen)
        self._lock = threading.Lock()
        self.switches = 0

    def locked(self, source: str = "") -> tuple[str, str] | None:
        """(source, instance) held for the slot of `source` (any source, for policy one)."""
        held = self._held.get(source if self.policy == keys.PER_SOURCE else "")
        return None if held is None else held[:2]

    def admit(self, source: str, instance: str, now: float) -> str | None:
        """None to take a sample of (source, instance) at `now` (monotonic s), else the
        detail of its drop."""
        if self.policy == keys.ANY_SOURCE:
            return None
        slot = source if self.policy == keys.PER_SOURCE else ""
        with self._lock:
            held = self._held.get(slot)
            if held is None or held[:2] == (source, instance):
                self._held[slot] = (source, instance, now)
                return None
            h_source, h_instance, seen = held
            if source == h_source and now - seen >= self.switch_after_s:
                self._held[slot] = (source, instance, now)
                self.switches += 1
                return None
        return (f"from {source}/{instance or '?'}: locked on {h_source}/{h_instance or '?'}"
                + ("" if source == h_source else " (another producer)"))
