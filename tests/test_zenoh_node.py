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
