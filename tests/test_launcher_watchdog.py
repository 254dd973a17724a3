"""The launcher's watchdog (launcher/watchdog.py): what it is told, and what it does at the end."""

from __future__ import annotations

import io
import signal

from activeteleop.tools.launcher.watchdog import Watchdog, watch


class FakeGroups:
    """Process groups that empty after a given number of signals, on a fake clock."""

    def __init__(self, stubborn: set[int] = frozenset(), gone: set[int] = frozenset()) -> None:
        self.alive = set()
        self.stubborn = set(stubborn)
        self.gone = set(gone)
        self.sent: list[tuple[int, str]] = []
        self.now = 0.0

    def exists(self, pgid: int) -> bool:
        return pgid not in self.gone

    def send(self, pgid: int, sig: signal.Signals) -> None:
        self.sent.append((pgid, sig.name))
        if sig == signal.SIGKILL or pgid not in self.stubborn:
            self.gone.add(pgid)

    def sleep(self, dt: float) -> None:
        self.now += dt

    def clock(self) -> float:
        return self.now


def test_it_keeps_the_groups_it_is_told_and_forgets_the_emptied_ones():
    dog = Watchdog()
    for line in ["+100\n", "+200\n", "+300\n", "-200\n", "-999\n", "+100\n"]:
        dog.feed(line)
    assert list(dog.groups) == [100, 300] and not dog.released
    dog.feed(".\n")
    assert dog.released


def test_lines_it_does_not_understand_are_ignored_and_never_name_groups_0_or_1():
    """killpg(0) is the watchdog's own group and 1 is init's: never taken, whatever it reads."""
    dog = Watchdog()
    for line in ["+0", "+1", "+-5", "+x", "hello", "", "+ 7", "-", "+", "+12abc"]:
        dog.feed(line)
    assert dog.groups == {} and not dog.released


def test_at_the_end_sigterm_to_every_group_then_sigkill_to_those_left_after_the_grace():
    groups = FakeGroups(stubborn={300}, gone={400})
    dog = Watchdog()
    for pgid in (100, 300, 400):
        dog.feed(f"+{pgid}")
    sent = dog.stop_all(2.0, groups.exists, groups.send, groups.sleep, groups.clock)
    assert sent == {"SIGTERM": [100, 300], "SIGKILL": [300]}
    assert groups.sent == [(100, "SIGTERM"), (300, "SIGTERM"), (300, "SIGKILL")]
    assert 2.0 <= groups.now < 2.1  # it waited the whole grace for the stubborn one


def test_groups_that_empty_on_sigterm_are_not_waited_for():
    groups = FakeGroups()
    dog = Watchdog()
    dog.feed("+100")
    assert dog.stop_all(5.0, groups.exists, groups.send, groups.sleep, groups.clock) == {
        "SIGTERM": [100], "SIGKILL": []}
    assert groups.now <= 0.05


def test_a_released_watchdog_does_nothing_and_an_abandoned_one_logs_what_it_did(monkeypatch):
    calls = []
    monkeypatch.setattr(Watchdog, "stop_all",
                        lambda self, grace: calls.append(grace) or {"SIGTERM": [7], "SIGKILL": []})
    log = io.StringIO()
    assert watch(iter(["+7\n", ".\n", "+8\n"]), Watchdog(), 1.5, log) == 0
    assert calls == [] and log.getvalue() == ""
    assert watch(iter(["+7\n"]), Watchdog(), 1.5, log) == 0
    assert calls == [1.5]
    assert log.getvalue() == ("watchdog: the launcher is gone; SIGTERM to process groups [7], "
                              "SIGKILL to []\n")
