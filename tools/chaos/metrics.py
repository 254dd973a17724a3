"""What a fault campaign measured (pure functions of what the monitor saw; times in seconds
of one monotonic clock)."""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from pathlib import Path

#: A traceback's first line in a service's log.
TRACEBACK = re.compile(r"^Traceback \(most recent call last\):", re.M)


def kept_fraction(before: Iterable[int], after: Iterable[int]) -> tuple[int, int]:
    """(features of `before` also in `after`, features in `before`)."""
    before = set(before)
    return len(before & set(after)), len(before)


def time_to_hover(kill_t: float, states: Sequence[tuple[float, bool]]) -> float | None:
    """Seconds from a kill to the first state after it that hovers ((time, hovering) pairs in
    time order), None when none came."""
    for t, hovering in states:
        if t >= kill_t and hovering:
            return t - kill_t
    return None


def tracebacks(logs: Path) -> list[str]:
    """'<log>: <the exception's last line>' of every traceback in a run's service logs."""
    found = []
    for path in sorted(logs.glob("*.log")):
        text = path.read_text(errors="replace")
        for match in TRACEBACK.finditer(text):
            tail = text[match.end():].splitlines()
            last = next((line for line in tail if line and not line.startswith(" ")), "?")
            found.append(f"{path.name}: {last.strip()}")
    return found
