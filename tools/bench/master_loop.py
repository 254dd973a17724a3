"""Benchmark of the master's 1 kHz device loop: the error of its actual period.

The loop is the master shell's (services/master/service.py), run in this process for
DURATION_S: Periodic(1000 Hz), the simulated operator (HumanArm with a seeded
WanderIntention), MasterNode.step under the force lock, the VelocityCommand published every 5
ticks and MasterState every 20 ticks through ZenohNode publishers (a loopback peer session;
nothing subscribes, so no force arrives and the force path costs nothing here: see
`bench latency`). Every tick records ``time.monotonic_ns()`` when `Periodic.wait` returns.

period error = (t[k+1] - t[k]) - 1 ms; lateness = wake-up time - the tick's deadline. Also the
Periodic's overrun count (ticks late by more than one period, whose deadlines are skipped) and
the number of periods over 2 ms. Printed, never asserted.

``--load`` runs a CPU hog (a busy Python process) on every core beside the loop, and the loop
four times: as it is, with the collector quieted (services/runtime/realtime.quiet_gc), in
SCHED_FIFO (realtime_thread), and with both, which is what the master service does.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import numpy as np

from activeteleop.protocol import messages
from activeteleop.tools.bench.latency import listen_endpoint
from activeteleop.tools.bench.rows import write_rows

RATE_HZ = 1000.0
DURATION_S = 10.0
TARGET_P99_MS = 1.0


#: (name, SCHED_FIFO, quiet collector) of the rows of --load.
VARIANTS = (("as is", False, False), ("quiet gc", False, True), ("SCHED_FIFO", True, False),
            ("SCHED_FIFO + quiet gc", True, True))


@contextmanager
def cpu_hogs(n: int):
    """n busy processes (one per core) for the duration of the block."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        time.sleep(0.5)
        yield hogs
    finally:
        for hog in hogs:
            hog.kill()
        for hog in hogs:
            hog.wait()


def run(duration_s: float = DURATION_S, fifo: bool = False,
        gc_quiet: bool = False) -> dict[str, float | int | str]:
    from activeteleop.services.master.node import MasterConfig, MasterNode
    from activeteleop.services.operator.arm import ArmParams, HumanArm, WanderIntention
    from activeteleop.services.runtime import realtime, zenoh_config
    from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode, now_ns

    os.environ[zenoh_config.ENV_LISTEN] = listen_endpoint()
    os.environ.pop(zenoh_config.ENV_CONNECT, None)
    node = MasterNode(MasterConfig(rate_hz=RATE_HZ))
    operator = HumanArm(ArmParams(acceptance=0.5),
                        WanderIntention(np.random.default_rng(1), speed=1.0),
                        node.config.velocity_scale)
    lock = threading.Lock()
    uav_xy = np.zeros(2)
    zn = ZenohNode("master", vehicle="bench-loop", install_signals=False)
    n_max = int(duration_s * RATE_HZ) + 10
    wake = np.zeros(n_max, dtype=np.int64)
    deadline = np.zeros(n_max, dtype=np.int64)
    refused = None
    thresholds = None
    try:
        cmd_pub = zn.publisher("command")
        state_pub = zn.publisher("state")
        if fifo:
            refused = realtime.realtime_thread()
        if gc_quiet:
            thresholds = realtime.quiet_gc()
        loop = Periodic(RATE_HZ, zn.stop)
        t0 = time.time_ns()
        end = time.monotonic_ns() + int(duration_s * 1e9)
        tick = 0
        stamp = now_ns()
        wake[0] = deadline[0] = time.monotonic_ns()
        while tick + 1 < n_max:
            t = messages.seconds(stamp)
            dev = node.device
            f_h = operator.force(messages.seconds(stamp - t0), dev.x, dev.xd, uav_xy.copy())
            with lock:
                out = node.step(t, f_h)
            if tick % 5 == 0:
                cmd_pub.put(messages.velocity_command(cmd_pub.header(stamp), out.v_s))
            if tick % 20 == 0:
                state_pub.put(messages.master_state(
                    state_pub.header(stamp), dev.x, dev.xd, out.r_m, out.f_m,
                    feedback_enabled=True, force_fresh=False))
            tick += 1
            stamp = loop.wait()
            wake[tick] = time.monotonic_ns()
            deadline[tick] = loop._next  # the deadline this tick waited for (monotonic ns)
            if wake[tick] >= end:
                break
        overruns = loop.overruns
    finally:
        if fifo and refused is None:
            realtime.normal_thread()
        if thresholds is not None:
            realtime.restore_gc(thresholds)
        zn.close()
    wake, deadline = wake[: tick + 1], deadline[1: tick + 1]
    periods = np.diff(wake)
    error = periods - int(1e9 / RATE_HZ)
    late = wake[1:] - deadline
    e = error * 1e-6
    return {
        "rate_hz": RATE_HZ, "ticks": int(periods.size), "duration_s": float(duration_s),
        "p50_ms": float(np.percentile(e, 50)), "p99_ms": float(np.percentile(e, 99)),
        "max_ms": float(e.max()), "min_ms": float(e.min()),
        "abs_p99_ms": float(np.percentile(np.abs(e), 99)),
        "late_p50_ms": float(np.percentile(late * 1e-6, 50)),
        "late_p99_ms": float(np.percentile(late * 1e-6, 99)),
        "overruns": int(overruns), "periods_over_2ms": int((periods > 2_000_000).sum()),
        "mean_rate_hz": float(periods.size / ((wake[-1] - wake[0]) * 1e-9)),
        "overrun_pct": float(100.0 * overruns / max(periods.size, 1)),
        "sched_fifo": bool(fifo and refused is None), "quiet_gc": bool(gc_quiet),
        "sched_fifo_refused": refused or "",
    }


def format_table(rows: list[dict]) -> str:
    head = ("ticks", "p50_ms", "p99_ms", "max_ms", "abs_p99_ms", "late_p99_ms", "overruns",
            "overrun_pct", "periods_over_2ms", "mean_rate_hz")
    lines = [f"{'variant':<24}" + " ".join(f"{h:>12}" for h in head)]
    for row in rows:
        cells = []
        for h in head:
            v = row[h]
            cells.append(f"{v:>12d}" if isinstance(v, int) else f"{v:>12.3f}")
        lines.append(f"{row.get('variant', ''):<24}" + " ".join(cells))
    return "\n".join(lines)


TARGET_OVERRUN_PCT = 0.1


def main(json_path: str | None = None, duration_s: float = DURATION_S,
         load: bool = False) -> int:
    cpus = os.cpu_count() or 1
    print(f"master loop at {RATE_HZ:.0f} Hz for {duration_s:.0f} s: period error = actual "
          "period - 1 ms (p50/p99/max), lateness = wake-up - deadline"
          + (f"; a CPU hog on each of the {cpus} cores" if load else ""))
    rows = []
    if load:
        with cpu_hogs(cpus):
            for i, (name, fifo, gc_quiet) in enumerate(VARIANTS, 1):
                print(f"  {i}/{len(VARIANTS)}: {name} ...", flush=True)
                rows.append({"variant": name, "load": True} | run(duration_s, fifo, gc_quiet))
    else:
        rows.append({"variant": "as is", "load": False} | run(duration_s))
    print(format_table(rows))
    print("loop of services/master/service.py in this process: HumanArm operator, MasterNode, "
          "VelocityCommand every 5 ticks and MasterState every 20 over Zenoh (loopback peer, "
          f"no subscriber); time.sleep to each deadline; {cpus} CPUs, shared")
    for row in rows:
        if row["sched_fifo_refused"]:
            print(f"  {row['variant']}: {row['sched_fifo_refused']}")
        met = row["p99_ms"] < TARGET_P99_MS and row["overrun_pct"] < TARGET_OVERRUN_PCT
        print(f"  {row['variant']}: p99 {row['p99_ms']:.3f} ms (< {TARGET_P99_MS:g}), overruns "
              f"{row['overrun_pct']:.3f} % (< {TARGET_OVERRUN_PCT:g}): "
              f"{'met' if met else 'NOT met'}")
    write_rows(json_path, rows)
    return 0
