"""The real-time measures of the master loop: SCHED_FIFO for its thread and a quiet collector,
and the bench that measures them."""

from __future__ import annotations

import gc
import os
import threading
from pathlib import Path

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


STACK = """
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
[services.vision]
command = "{python} -m activeteleop run vision"
depends_on = ["uav-sim"]
[services.estimator]
command = "{python} -m activeteleop run estimator"
depends_on = ["vision"]
[services.master]
command = "{python} -m activeteleop run master"
depends_on = ["estimator"]
"""
ZENOH_THREADS = ("rx-", "tx-", "acc-", "app-", "net-")


def _threads(pid: int) -> list[tuple[str, int, int]]:
    """(name, policy, priority) of each thread of a process."""
    out = []
    for task in os.scandir(f"/proc/{pid}/task"):
        tid = int(task.name)
        try:
            name = Path(task.path, "comm").read_text().strip()
            out.append((name, os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority))
        except OSError:         # the thread ended meanwhile
            pass
    return out


def test_the_stack_runs_its_loops_and_its_perception_chain_at_their_priorities(tmp_path):
    """The shipped defaults (runtime/realtime.py's table) on real processes: vision and the
    estimator whole, their Zenoh threads included; the master's loop above its session
    threads; the simulator's loop and its render thread, its Zenoh threads left normal."""
    from activeteleop.tools.launcher.background import running_stack

    allowed = _in_thread(lambda: realtime.realtime_thread(1)) is None
    with running_stack(tmp_path, STACK, "master") as (sup, _bus, lines):
        pids = {name: sup.pids[name][-1] for name in ("uav-sim", "vision", "estimator", "master")}
        threads = {name: _threads(pid) for name, pid in pids.items()}
        main = {name: (os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority)
                for name, pid in pids.items()}
    fifo = os.SCHED_FIFO
    if not allowed:         # an unprivileged user: everything normal, and each log says so
        for name in pids:
            assert all(policy != fifo for _, policy, _ in threads[name]), name
            log = (tmp_path / "out" / "logs" / f"{name}.log").read_text()
            assert "SCHED_FIFO refused" in log, name
        return
    for name in ("vision", "estimator"):
        assert main[name] == (fifo, realtime.PERCEPTION), name
        zenoh = [t for t in threads[name] if t[0].startswith(ZENOH_THREADS)]
        assert zenoh and all(t[1:] == (fifo, realtime.PERCEPTION) for t in zenoh), zenoh
    master = threads["master"]
    assert [t for t in master if t[1:] == (fifo, realtime.MASTER_LOOP)], master
    zenoh = [t for t in master if t[0].startswith(ZENOH_THREADS)]
    assert zenoh and all(t[1:] == (fifo, realtime.MASTER_SESSION) for t in zenoh), zenoh
    sim = threads["uav-sim"]
    assert sum(t[1:] == (fifo, realtime.SIM_LOOP) for t in sim) == 1, sim
    own = [t for t in sim if not t[0].startswith(ZENOH_THREADS)]
    assert sum(t[1:] == (fifo, realtime.SIM_RENDER) for t in own) == 1, sim
    # Zenoh's threads stay normal, but for one it may start on demand from the render
    # thread's put, which inherits the render thread's policy
    assert all(t[1] != fifo or t[2] == realtime.SIM_RENDER for t in sim
               if t[0].startswith(ZENOH_THREADS)), sim
