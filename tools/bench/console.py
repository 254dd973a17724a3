"""Benchmark of the pilot's dead-man through the console: how soon a let-go reaches the bus,
the master's command and the UAV (`activeteleop bench console`).

The console stack of the browser tests (uav-sim, the master with operator = "console", the
operator-console) and one page in Debian's headless Chromium (playwright, a development
dependency). Each round: drag the stick to 60 % east, hold 0.5 s, then either release the
pointer or blur the page; the times from that instant (time.monotonic, this process) to:

- input: the first OperatorInput on the bus with the dead-man released;
- command: the first VelocityCommand under 1 % of the flying speed;
- hover: the first UavState slower than 0.05 m/s (uav-sim's model (8) follows the command).

Printed as a table of median and max per measure over the rounds, and as JSON with --json.
The console's budget is 200 ms to a zero command, the issue's 0.5 s to hover; nothing here is
asserted.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.bench.rows import write_rows
from activeteleop.tools.dev.console_browser import (
    SIM_SERVICES,
    browser,
    open_page,
    stack,
    stick_centre,
)

ROUNDS = 8
DEFLECTION = 0.6
SPEED_FRACTION = 0.01
HOVER_MPS = 0.05


def _first(samples: list, predicate) -> float | None:
    return next((t for t, m in samples if predicate(m)), None)


def _speed(v: pb.Vector2 | pb.Vector3) -> float:
    return float(np.hypot(v.x, v.y))


def measure(rounds: int = ROUNDS) -> list[dict]:
    times: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp, stack(Path(tmp), SIM_SERVICES) as (
            url, bus, _), browser() as b:
        bus.follow("uav", "uav-sim", "state", pb.UavState)
        bus.follow("command", "master", "command", pb.VelocityCommand)
        bus.follow("input", "operator", "input", pb.OperatorInput)
        page = open_page(b, url, [])
        page.wait_for_function("document.getElementById('no-image').hidden", timeout=20000)
        cx, cy, radius = stick_centre(page)
        for k in range(rounds):
            for how in ("release", "blur"):
                page.mouse.move(cx, cy)
                page.mouse.down()
                page.mouse.move(cx + DEFLECTION * radius, cy, steps=3)
                flying = bus.wait("uav", lambda m: m.velocity_mps.x > 1.5, 5)
                time.sleep(0.5)
                if how == "release":
                    page.mouse.up()
                else:
                    page.evaluate("window.dispatchEvent(new Event('blur'))")
                t0 = time.monotonic()
                time.sleep(1.0)
                stop = SPEED_FRACTION * _speed(flying.velocity_mps)
                found = {
                    "input": _first(bus.since("input", t0), lambda m: not m.deadman),
                    "command": _first(bus.since("command", t0),
                                      lambda m, stop=stop: _speed(m.v_s_mps) < stop),
                    "hover": _first(bus.since("uav", t0),
                                    lambda m: _speed(m.velocity_mps) < HOVER_MPS)}
                for name, t in found.items():
                    times.setdefault((how, name), []).append(np.nan if t is None else t - t0)
                page.mouse.up()
                time.sleep(0.5)
            print(f"round {k + 1}/{rounds}", flush=True)
    return [{"let_go": how, "to": name, "rounds": len(v),
             "median_ms": float(np.nanmedian(v) * 1e3), "max_ms": float(np.nanmax(v) * 1e3),
             "missed": int(np.isnan(v).sum())}
            for (how, name), v in times.items()]


def main(json_path: str | None = None, rounds: int = ROUNDS) -> int:
    rows = measure(rounds)
    print(f"{'let go':<8} {'to':<8} {'rounds':>6} {'median ms':>10} {'max ms':>8} {'missed':>6}")
    for r in rows:
        print(f"{r['let_go']:<8} {r['to']:<8} {r['rounds']:>6} {r['median_ms']:>10.1f} "
              f"{r['max_ms']:>8.1f} {r['missed']:>6}")
    write_rows(json_path, rows)
    return 0
