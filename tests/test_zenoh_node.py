"""The real-time loop of the service shells, and their settings files."""

from __future__ import annotations

import re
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


def test_refused_messages_are_logged_at_a_limited_rate_with_their_count(caplog):
    import logging

    import numpy as np
    import zenoh

    from activeteleop.protocol import keys, messages
    from activeteleop.services.runtime import zenoh_config
    from activeteleop.services.runtime.zenoh_node import Publisher

    now = [100.0]
    session = zenoh.open(zenoh_config.peer_config(listen=zenoh_config.LOOPBACK_LISTEN))
    try:
        pub = Publisher(session, keys.key("uav1", "estimator", "force"), "estimator",
                        log_interval_s=5.0, clock=lambda: now[0])

        def put(f_a) -> bool:
            return pub.put(messages.assistive_force(pub.header(1), f_a, np.zeros(2), 1))

        caplog.set_level(logging.WARNING, logger="activeteleop.services.runtime.zenoh_node")
        for t in (100.0, 101.0, 104.9, 105.0, 105.1, 120.0):
            now[0] = t
            assert not put([np.nan, 0.0])
        assert put([0.1, 0.0])
        lines = [r.getMessage() for r in caplog.records]
        assert len(lines) == 3 and pub.refused == 6 and pub.sent == 1
        line = re.compile(r"dropped (\d+) payload\(s\) on activeteleop/v1/uav1/estimator/"
                          r"force since the last report; last: refused "
                          r"\(activeteleop\.v1\.AssistiveForce: non-finite f_a_n\)")
        counts = [int(line.fullmatch(text).group(1)) for text in lines]
        assert counts == [1, 3, 2]  # at 100, 105 (101, 104.9, 105) and 120 (105.1, 120)
        assert pub.refusals.by_kind() == {"refused": 6}
    finally:
        session.close()
