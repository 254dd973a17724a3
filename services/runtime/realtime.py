"""What a hard-rate loop (the master's 1 kHz device loop) asks of the operating system.

- `realtime_thread(priority)`: the calling thread into SCHED_FIFO at `priority` (Linux; root or
  CAP_SYS_NICE, or an RLIMIT_RTPRIO that allows it). It then runs before every normal thread
  of the machine when it wakes up, so a CPU hog beside it no longer delays its ticks. Threads
  started later by this thread inherit the policy, so call it in the loop's thread after the
  Zenoh session and the other threads exist. The kernel's real-time throttling (by default
  95 % of each second) keeps a runaway loop from freezing the machine.
- `quiet_gc()`: the garbage collector's full passes over a large heap are the other stall of a
  Python loop (several ms). Everything allocated during start-up is moved out of its reach
  (`gc.freeze`) and the thresholds of the older generations are raised; the young generation is
  still collected, so a reference cycle made later is freed.

Neither is required: where the system refuses, the loop runs as before and the caller logs why.
The figures are in docs/benchmarks.md (`activeteleop bench master-loop --load`, `bench stack`).

The stack's priorities, highest first (the shipped settings' defaults; recorder, viz and
preview run at normal priority and nice 10):

- 49 the master's 1 kHz loop (MASTER_LOOP);
- 47 the master's session threads, Zenoh's and its callbacks (MASTER_SESSION): they hold the
  interpreter lock the loop needs, so nothing below the loop may preempt them;
- 45 the simulator's 200 Hz loop (SIM_LOOP);
- 40 vision and the estimator, each a whole process (PERCEPTION): the image's path to the
  pilot's hand. Set before the Zenoh session opens, so that its threads inherit it, an image
  or its bearings are taken up the moment they arrive instead of waiting for a core behind
  the normal processes (docs/benchmarks.md: image -> force p99 at the recorder from 33 to
  20 ms, at the master 16.5 ms);
- 38 the simulator's camera, its render thread (SIM_RENDER).

Each of them works in bursts of a few ms at most and sleeps between: together they use about
a third of the two cores, and the kernel's throttling bounds a runaway one.
"""

from __future__ import annotations

import gc
import os

#: SCHED_FIFO priority of the master loop: above the kernel's threaded interrupts' default
#: (50) would starve them, so just below.
MASTER_LOOP = 49
MASTER_SESSION = 47
SIM_LOOP = 45
PERCEPTION = 40
SIM_RENDER = 38


def realtime_thread(priority: int = MASTER_LOOP) -> str | None:
    """Put the calling thread in SCHED_FIFO at `priority`; None when done, else why not."""
    if not hasattr(os, "sched_setscheduler"):
        return "this system has no sched_setscheduler"
    try:
        low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(
            os.SCHED_FIFO)
        if not low <= priority <= high:
            return f"priority {priority} is outside SCHED_FIFO's {low}..{high}"
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return f"SCHED_FIFO refused: {exc.strerror or exc}"
    return None


def realtime_loop(priority: int = MASTER_LOOP) -> str:
    """What a hard-rate loop asks for, from its own thread: SCHED_FIFO at `priority` (where
    the system allows) and a quiet collector; says which, for the service's log."""
    refused = realtime_thread(priority)
    quiet_gc()
    return f"{refused or f'SCHED_FIFO priority {priority}'}, collector quieted"


def normal_thread() -> None:
    """Back to the normal policy (SCHED_OTHER) for the calling thread."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def quiet_gc(young: int = 10_000) -> tuple[int, int, int]:
    """Freeze what exists now out of the collector's reach and collect the older generations
    rarely (module doc); returns the thresholds before, for `restore_gc`."""
    before = gc.get_threshold()
    gc.collect()
    gc.freeze()
    gc.set_threshold(young, 1000, 1000)
    return before


def restore_gc(thresholds: tuple[int, int, int]) -> None:
    gc.unfreeze()
    gc.set_threshold(*thresholds)
