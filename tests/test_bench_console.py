"""`activeteleop bench console` finds every let-go on the bus (one round; timings are printed
by the benchmark, not asserted)."""

from __future__ import annotations

import math

from activeteleop.tools.bench import console


def test_one_round_sees_each_let_go_reach_the_input_the_command_and_the_uav():
    rows = console.measure(rounds=1)
    assert {(r["let_go"], r["to"]) for r in rows} == {
        (how, to) for how in ("release", "blur") for to in ("input", "command", "hover")}
    assert all(r["missed"] == 0 and math.isfinite(r["median_ms"]) and r["median_ms"] > 0
               for r in rows)
