"""The launcher's watchdog: it stops the stack's process groups when the launcher dies.

A launcher killed with SIGKILL cannot stop its services, and they are in sessions of their own,
so nothing else would. So `Supervisor.run` starts this watchdog first, in a session of its own,
with a pipe on its stdin that only the launcher holds, and tells it every process group it
starts and every group that has emptied:

    +<pgid>     a service's process group now exists
    -<pgid>     that group is gone (its number may be reused: forget it)
    .           the launcher has stopped its stack itself: exit without doing anything

End of input without ``.`` means the launcher is gone (killed, crashed): the watchdog sends
SIGTERM to every group it knows, waits up to ``--grace`` seconds for them to empty, then sends
SIGKILL to those left, and exits.

    python -m activeteleop.tools.launcher.watchdog [--grace S] [--log FILE]
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable, Iterable
from typing import IO

from activeteleop.tools.launcher.supervisor import group_alive, signal_group

CLEAN_EXIT = "."


class Watchdog:
    """The groups the launcher has told about, and what to do when it is gone."""

    def __init__(self) -> None:
        self.groups: dict[int, None] = {}  # in the order they were started
        self.released = False

    def feed(self, line: str) -> None:
        """One line from the launcher; a line that is not understood is ignored."""
        line = line.strip()
        if line == CLEAN_EXIT:
            self.released = True
        elif line[:1] in "+-" and line[1:].isdigit() and int(line[1:]) > 1:
            pgid = int(line[1:])
            if line[0] == "+":
                self.groups[pgid] = None
            else:
                self.groups.pop(pgid, None)

    def stop_all(self, grace_s: float, exists: Callable[[int], bool] = group_alive,
                 send: Callable[[int, signal.Signals], None] = signal_group,
                 sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic) -> dict[str, list[int]]:
        """SIGTERM to every group, SIGKILL after grace_s to those still there.

        Returns the groups sent each signal: {"SIGTERM": [...], "SIGKILL": [...]}.
        """
        termed = [pgid for pgid in self.groups if exists(pgid)]
        for pgid in termed:
            send(pgid, signal.SIGTERM)
        deadline = clock() + grace_s
        left = termed
        while left and clock() < deadline:
            sleep(0.05)
            left = [pgid for pgid in left if exists(pgid)]
        for pgid in left:
            send(pgid, signal.SIGKILL)
        return {"SIGTERM": termed, "SIGKILL": left}


def watch(lines: Iterable[str], dog: Watchdog, grace_s: float, log: IO[str] | None) -> int:
    """Feed lines until the end of input; then stop the groups unless released."""
    for line in lines:
        dog.feed(line)
        if dog.released:
            return 0
    sent = dog.stop_all(grace_s)
    if log is not None:
        log.write(f"watchdog: the launcher is gone; SIGTERM to process groups {sent['SIGTERM']}"
                  f", SIGKILL to {sent['SIGKILL']}\n")
        log.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    parser.add_argument("--grace", type=float, default=2.0,
                        help="seconds between SIGTERM and SIGKILL (default 2)")
    parser.add_argument("--log", default=None, help="append what it did to this file")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher's job; we wait for its end
    log = None if args.log is None else open(args.log, "a", encoding="utf-8")  # noqa: SIM115
    try:
        return watch(sys.stdin, Watchdog(), args.grace, log)
    finally:
        if log is not None:
            log.close()


if __name__ == "__main__":
    raise SystemExit(main())
