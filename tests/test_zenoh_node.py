"""The real-time loop of the service shells."""

from __future__ import annotations

import time

from activeteleop.services.runtime.zenoh_node import Periodic


def test_periodic_reports_the_deadlines_a_late_wake_up_skipped():
    loop = Periodic(1000.0)
    loop.wait()
    assert loop.skipped == 0
    time.sleep(0.006)
    loop.wait()
    assert loop.skipped >= 4 and loop.overruns == 1
    loop.wait()
    assert loop.skipped == 0 and loop.ticks == 3


def test_arrival_refuses_future_and_stale_stamps():
    from activeteleop.services.runtime.zenoh_node import FUTURE_TOLERANCE_S, arrival_verdict

    now = 1_700_000_000_000_000_000
    assert arrival_verdict(now - 10_000_000, now, max_age_s=0.2) is None
    assert arrival_verdict(now + int(0.1e9), now, max_age_s=0.2) is None  # small clock offset
    ahead = arrival_verdict(now + int((FUTURE_TOLERANCE_S + 3600) * 1e9), now, None)
    assert ahead is not None and ahead[0] == "future"
    old = arrival_verdict(now - int(0.3e9), now, max_age_s=0.2)
    assert old is not None and old[0] == "stale"
    assert arrival_verdict(now - int(30e9), now, max_age_s=None) is None
