"""The real-time measures of the master loop: SCHED_FIFO for its thread and a quiet collector,
and the bench that measures them."""

from __future__ import annotations

import gc
import os
import threading

from activeteleop.services.runtime import realtime
from activeteleop.tools.bench import master_loop


def _in_thread(fn):
    out = {}

    def body():
        out["result"] = fn()

    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    return out["result"]


def test_a_thread_goes_into_sched_fifo_and_back_or_says_why_not():
    def body():
        refused = realtime.realtime_thread(10)
        policy = os.sched_getscheduler(0)
        priority = os.sched_getparam(0).sched_priority
        if refused is None:
            realtime.normal_thread()
        return refused, policy, priority, os.sched_getscheduler(0)

    refused, policy, priority, after = _in_thread(body)
    if refused is None:
        assert (policy, priority, after) == (os.SCHED_FIFO, 10, os.SCHED_OTHER)
    else:
        assert refused.startswith("SCHED_FIFO refused: ") and policy == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's own thread never changed
    high = os.sched_get_priority_max(os.SCHED_FIFO)
    assert _in_thread(lambda: realtime.realtime_thread(high + 1)) == \
        f"priority {high + 1} is outside SCHED_FIFO's 1..{high}"


def test_a_loop_asks_for_both_and_says_what_it_got():
    before = gc.get_threshold()

    def body():
        said = realtime.realtime_loop(11)
        got = (os.sched_getscheduler(0), gc.get_threshold())
        realtime.normal_thread()
        return said, got

    try:
        said, (policy, thresholds) = _in_thread(body)
    finally:
        realtime.restore_gc(before)
    assert said.endswith(", collector quieted") and thresholds[1:] == (1000, 1000)
    if said.startswith("SCHED_FIFO priority 11"):
        assert policy == os.SCHED_FIFO
    else:
        assert said.startswith("SCHED_FIFO refused: ") and policy == os.SCHED_OTHER


def test_the_quiet_collector_freezes_the_heap_raises_thresholds_and_is_undone():
    before = gc.get_threshold()
    saved = realtime.quiet_gc(5000)
    try:
        assert saved == before
        assert gc.get_freeze_count() > 0
        assert gc.get_threshold() == (5000, 1000, 1000)
        assert gc.isenabled()
    finally:
        realtime.restore_gc(saved)
    assert gc.get_freeze_count() == 0 and gc.get_threshold() == before


def test_the_master_loop_bench_row_has_its_figures():
    row = master_loop.run(0.3, fifo=True, gc_quiet=True)
    for key in ("ticks", "p50_ms", "p99_ms", "max_ms", "abs_p99_ms", "late_p99_ms", "overruns",
                "overrun_pct", "periods_over_2ms", "mean_rate_hz", "sched_fifo", "quiet_gc",
                "sched_fifo_refused"):
        assert key in row, key
    assert 150 < row["ticks"] <= 310 and row["quiet_gc"] is True
    assert row["sched_fifo"] == (row["sched_fifo_refused"] == "")
    assert os.sched_getscheduler(0) == os.SCHED_OTHER and gc.get_freeze_count() == 0
