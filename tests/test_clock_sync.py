"""The other host's clock over the link (services/runtime/clock_sync.py): the estimate of one
exchange, the shortest round trip kept, an old estimate unknown again, the engage rule; and a
real query to a Zenoh session that serves a clock 80 ms ahead."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from activeteleop.services.runtime import clock_sync, zenoh_config
from activeteleop.services.runtime.clock_sync import ClockOffset, Exchange

MS = 1_000_000


def test_one_exchange_gives_the_offset_at_the_midpoint():
    e = Exchange(t0_ns=1000 * MS, remote_ns=1030 * MS, t1_ns=1020 * MS, at_s=0.0)
    assert e.round_trip_ns == 20 * MS
    assert e.offset_ns == 20 * MS                 # 1030 - (1000 + 1020) / 2


def test_the_shortest_round_trip_wins_and_an_old_estimate_is_unknown():
    clock = ClockOffset(window=4, stale_s=10.0)
    assert clock.offset_s(0.0) is None
    clock.add(Exchange(0, 40 * MS, 60 * MS, at_s=1.0))            # rtt 60, offset +10
    clock.add(Exchange(0, 7 * MS, 4 * MS, at_s=2.0))              # rtt 4, offset +5
    clock.add(Exchange(0, 100 * MS, 30 * MS, at_s=3.0))           # rtt 30, offset +85
    assert clock.offset_s(3.0) == pytest.approx(0.005)
    assert clock.offset_s(12.5) == pytest.approx(0.085)           # the rtt-4 one is stale
    assert clock.offset_s(13.5) is None
    clock.add(Exchange(10 * MS, 0, 5 * MS, at_s=14.0))            # our clock stepped back
    assert clock.offset_s(14.0) is None


def test_engage_waits_for_a_known_offset_within_50_ms():
    clock = ClockOffset()
    assert "unknown" in clock.engage_refusal(0.0)
    clock.add(Exchange(0, 42 * MS, 4 * MS, at_s=0.0))             # +40 ms, +-2 ms
    assert clock.engage_refusal(0.0) is None
    far = ClockOffset()
    far.add(Exchange(0, 51 * MS, 2 * MS, at_s=0.0))               # +50 ms, +-1 ms
    assert "differ by +50.0 ms (+-1.0 ms), over 50 ms" in far.engage_refusal(0.0)
    assert clock_sync.SameHost().engage_refusal(0.0) is None
    assert clock_sync.SameHost().offset_s(0.0) == 0.0


def _peer(listen=(), connect=()) -> zenoh.Session:
    c = zenoh_config.peer_config(listen=list(listen) or ["tcp/127.0.0.1:0"], connect=connect)
    c.insert_json5("scouting/gossip/enabled", json.dumps(False))
    return zenoh.open(c)


@pytest.mark.parametrize("ahead_ms, refused", [(80, True), (10, False)])
def test_a_clock_ahead_is_measured_over_zenoh(ahead_ms, refused):
    endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
    vehicle = _peer(listen=[endpoint])
    ground = _peer(connect=[endpoint])
    served = clock_sync.serve(vehicle, "vehicle",
                              clock=lambda: time.time_ns() + ahead_ms * MS)
    watch = clock_sync.ClockWatch(ground, "vehicle", period_s=0.1)
    try:
        deadline = time.monotonic() + 5.0
        while watch.answers < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert watch.answers >= 5
        offset = watch.offset.offset_s(time.monotonic())
        assert offset == pytest.approx(ahead_ms * 1e-3, abs=0.005)
        assert (watch.offset.engage_refusal(time.monotonic()) is not None) == refused
    finally:
        watch.close()
        served.undeclare()
        ground.close()
        vehicle.close()


def test_the_edges_of_the_estimate():
    clock = ClockOffset(window=2, stale_s=10.0)
    clock.add(Exchange(5 * MS, 9 * MS, 5 * MS, at_s=0.0))        # a zero round trip counts
    assert clock.offset_s(10.0) == pytest.approx(0.004)          # exactly stale_s old: fresh
    clock.add(Exchange(0, 0, 30 * MS, at_s=1.0))
    clock.add(Exchange(0, 0, 20 * MS, at_s=2.0))                 # the window of 2 drops the first
    assert clock.best(2.0).round_trip_ns == 20 * MS


def test_the_engage_bound_is_the_offset_plus_half_the_round_trip():
    def refusal(offset_ms: float, rtt_ms: float) -> str | None:
        clock = ClockOffset()
        clock.add(Exchange(0, int((offset_ms + rtt_ms / 2) * MS), int(rtt_ms * MS), at_s=0.0))
        return clock.engage_refusal(0.0)
    assert refusal(48.0, 4.0) is None                             # 50 ms exactly: allowed
    assert refusal(40.0, 16.0) is None                            # 48 ms
    assert refusal(45.0, 12.0) == (
        "the clocks differ by +45.0 ms (+-6.0 ms), over 50 ms: synchronise them (chrony or PTP, "
        "docs/security.md)")
    assert refusal(-60.0, 2.0).startswith("the clocks differ by -60.0 ms")
    assert ClockOffset().engage_refusal(0.0) == (
        "the ground's clock offset is unknown (no answer over the link yet)")


def test_a_watch_counts_its_answers_and_says_when_none_came():
    endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
    vehicle = _peer(listen=[endpoint])
    ground = _peer(connect=[endpoint])
    watch = clock_sync.ClockWatch(ground, "vehicle", period_s=60.0)   # asks once, at start
    try:
        time.sleep(0.3)
        assert watch.ask() is False and watch.answers == 0          # nobody serves the clock
        served = clock_sync.serve(vehicle, "vehicle")
        time.sleep(0.3)
        assert watch.ask() is True and watch.ask() is True
        assert watch.answers == 2
        served.undeclare()
    finally:
        watch.close()
        ground.close()
        vehicle.close()
