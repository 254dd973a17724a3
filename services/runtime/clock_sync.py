"""The other host's clock, compared over the link (docs/security.md, "Clocks").

Each host's router answers queries on ``hosts/<role>/clock`` with its wall clock (ns since
the epoch, decimal). A node of a multi-host deployment asks the other host's router once a
second: with t0 and t1 its own clock before and after, and t_r the answer,

    offset = t_r - (t0 + t1) / 2,      uncertainty = (t1 - t0) / 2,

the other clock minus ours, as NTP's client does for one exchange. Of the last WINDOW
exchanges, the one with the shortest round trip is kept (its answer was least delayed); an
estimate older than STALE_S is unknown again. Freshness checks of messages from the other host
compare their stamps with ``now + offset`` (ZenohNode.subscribe); engage is refused while the
offset is unknown or over MAX_ENGAGE_OFFSET_S (the MAVLink bridge).

On one host there is one clock: the offset is zero and known.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from activeteleop.protocol import access

WINDOW = 8
PERIOD_S = 1.0
STALE_S = 10.0
MAX_ENGAGE_OFFSET_S = 0.050


@dataclass(frozen=True)
class Exchange:
    t0_ns: int
    remote_ns: int
    t1_ns: int
    at_s: float                      # local monotonic time of t1

    @property
    def round_trip_ns(self) -> int:
        return self.t1_ns - self.t0_ns

    @property
    def offset_ns(self) -> float:
        return self.remote_ns - (self.t0_ns + self.t1_ns) / 2


class ClockOffset:
    """The offset estimate of the module docstring, from the exchanges given to `add`."""

    def __init__(self, window: int = WINDOW, stale_s: float = STALE_S) -> None:
        self.exchanges: deque[Exchange] = deque(maxlen=window)
        self.stale_s = stale_s
        self.lock = threading.Lock()

    def add(self, exchange: Exchange) -> None:
        if exchange.round_trip_ns < 0:
            return                        # our clock stepped back during the exchange
        with self.lock:
            self.exchanges.append(exchange)

    def best(self, now_s: float) -> Exchange | None:
        """The exchange of the shortest round trip among the fresh ones, or None."""
        with self.lock:
            fresh = [e for e in self.exchanges if now_s - e.at_s <= self.stale_s]
        return min(fresh, key=lambda e: e.round_trip_ns, default=None)

    def offset_s(self, now_s: float) -> float | None:
        """The other clock minus ours (s), or None when unknown."""
        e = self.best(now_s)
        return None if e is None else e.offset_ns * 1e-9

    def engage_refusal(self, now_s: float, limit_s: float = MAX_ENGAGE_OFFSET_S) -> str | None:
        """Why engage must wait (unknown or too large an offset), or None."""
        e = self.best(now_s)
        if e is None:
            return "the ground's clock offset is unknown (no answer over the link yet)"
        bound = abs(e.offset_ns) + e.round_trip_ns / 2
        if bound > limit_s * 1e9:
            return (f"the clocks differ by {e.offset_ns * 1e-6:+.1f} ms "
                    f"(+-{e.round_trip_ns * 0.5e-6:.1f} ms), over {limit_s * 1e3:g} ms: "
                    "synchronise them (chrony or PTP, docs/security.md)")
        return None


class SameHost(ClockOffset):
    """One host, one clock: zero and always known."""

    def offset_s(self, now_s: float) -> float | None:
        return 0.0

    def engage_refusal(self, now_s: float, limit_s: float = MAX_ENGAGE_OFFSET_S) -> str | None:
        return None


def serve(session: zenoh.Session, role: str,
          clock: Callable[[], int] = time.time_ns) -> zenoh.Queryable:
    """Answer queries on the role's clock key with this host's clock (the router does it)."""
    key = access.clock_key(role)

    def on_query(query: zenoh.Query) -> None:
        query.reply(key, str(clock()).encode())
    return session.declare_queryable(key, on_query)


class ClockWatch:
    """Asks the other host's clock every `period_s` on a daemon thread; `offset` holds the
    estimate."""

    def __init__(self, session: zenoh.Session, other_role: str,
                 period_s: float = PERIOD_S) -> None:
        self.session, self.key, self.period_s = session, access.clock_key(other_role), period_s
        self.offset = ClockOffset()
        self.answers = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="clock-watch", daemon=True)
        self._thread.start()

    def ask(self) -> bool:
        t0 = time.time_ns()
        for reply in self.session.get(self.key, timeout=max(self.period_s, 0.5)):
            t1 = time.time_ns()
            if reply.ok is None:
                continue
            try:
                remote = int(reply.ok.payload.to_bytes())
            except ValueError:
                continue
            self.offset.add(Exchange(t0, remote, t1, time.monotonic()))
            self.answers += 1
            return True
        return False

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.ask()
            except Exception:  # a closed session at shutdown: nothing to estimate any more
                if self._stop.is_set():
                    return
            self._stop.wait(self.period_s)

    def close(self) -> None:
        self._stop.set()
