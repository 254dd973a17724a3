"""`activeteleop bench stack` (tools/bench/stack.py): the /proc reading, the loop counts of
the logs, the summary and its goals, and the command's JSON at a reduced duration (its
figures are measured, never asserted)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from activeteleop.tools.bench import arrivals, stack

ROOT = Path(__file__).resolve().parents[1]


def test_a_stat_line_is_read_past_a_name_with_spaces_and_parentheses():
    line = ("4242 (python (worker) 1) S 1 4200 4200 0 -1 4194560 100 0 0 0 "
            "150 30 0 0 20 0 3 0 1000 123456789 2048 18446744073709551615")
    assert stack.parse_stat(line) == (4200, 180, 2048)
    pgrp, ticks, rss = stack.parse_stat(Path("/proc/self/stat").read_text())
    assert pgrp == os.getpgrp() and ticks >= 0 and rss > 0


def test_the_meter_gives_a_share_of_one_core_between_its_samples(monkeypatch):
    usage = iter([{7: (100, 4096)}, {7: (150, 8192)}, {9: (5, 4096)}, {9: (25, 4096)}])
    monkeypatch.setattr(stack, "group_usage", lambda groups: next(usage))
    meter = stack.CpuMeter()
    meter.sample({"uav-sim": 7}, 10.0)
    meter.sample({"uav-sim": 7}, 12.0)
    assert meter.cpu_percent("uav-sim") == 100.0 * 50 / stack.CLOCK_TICKS / 2.0
    assert meter.rss_peak["uav-sim"] == 8192 and meter.cpu_percent("vision") is None
    meter.sample({"uav-sim": 9}, 13.0)          # restarted: a new process group
    meter.sample({"uav-sim": 9}, 14.0)
    assert meter.cpu_percent("uav-sim") == 100.0 * (50 + 20) / stack.CLOCK_TICKS / 4.0


def test_loop_counts_come_from_the_services_last_stop_line(tmp_path):
    (tmp_path / "uav-sim.log").write_text("x stopping after 10 ticks (1 overruns)\n"
                                          "y stopping after 2000 ticks (5 overruns)\n")
    (tmp_path / "master.log").write_text("nothing\n")
    assert stack.loop_counts(tmp_path) == {
        "uav-sim": {"ticks": 2000, "overruns": 5, "overrun_percent": 0.25}}


def test_a_fleets_loops_are_counted_each_and_added_up(tmp_path):
    (tmp_path / "uav-sim-1.log").write_text("stopping after 1000 ticks (10 overruns)\n")
    (tmp_path / "uav-sim-2.log").write_text("stopping after 3000 ticks (0 overruns)\n")
    (tmp_path / "master.log").write_text("stopping after 5000 ticks (1 overruns)\n")
    loops = stack.loop_counts(tmp_path, {"uav-sim-1": "uav-sim", "uav-sim-2": "uav-sim",
                                         "master": "master", "vision-1": "vision"})
    assert loops["uav-sim-1"]["overrun_percent"] == 1.0
    assert loops["uav-sim"] == {"ticks": 4000, "overruns": 10, "overrun_percent": 0.25}
    assert loops["master"]["ticks"] == 5000 and set(loops) == {"uav-sim-1", "uav-sim-2",
                                                                "uav-sim", "master"}


def test_a_fleets_rates_are_also_given_per_vehicle_and_the_goal_reads_those():
    summary = {"rates": {"uav_state": {"rate_hz": 597.0}, "command": {"rate_hz": 400.0},
                         "bearings": {"rate_hz": None}}}
    s = stack.measured("fleet", 60.0, True, stack.CpuMeter(), {}, summary, {}, vehicles=3)
    assert s["rates"] == {"uav_state_hz": 597.0, "command_hz": 400.0, "bearings_hz": None}
    assert s["rates_per_vehicle"] == {"uav_state_hz": 199.0}
    telemetry = next(g for g in s["goals"] if g["goal"].startswith("telemetry"))
    assert telemetry == {"goal": "telemetry at 200 Hz within 2 %", "measured": 199.0,
                         "met": True}
    assert "| uav_state | 597.0 | 199.0 |" in stack.tables(s)


def test_the_goals_say_met_missed_or_unknown():
    s = {"paths": {"image_to_force": {"p99_ms": 12.0}}, "total": {}}
    assert stack.goal_row(s, "a", ("paths", "image_to_force", "p99_ms"), "<", 20.0)["met"]
    assert stack.goal_row(s, "b", ("paths", "image_to_force", "p99_ms"), "<", 10.0)["met"] \
        is False
    assert stack.goal_row(s, "c", ("total", "cpu_percent_of_machine"), "<", 70.0)["met"] is None


def test_world_options_become_uav_sim_settings(tmp_path):
    assert stack.world_settings(225, "640x480") == {"n_features": 225, "half_width": 70.0,
                                                    "width": 640, "height": 480}
    assert stack.world_settings(None, None) == {}
    for bad in ((0, None), (None, "640")):
        with pytest.raises(ValueError, match="--features|--image"):
            stack.world_settings(*bad)
    text = stack._stack_text(ROOT / "deploy" / "sim.toml", tmp_path, False, {"width": 640})
    assert f"run uav-sim --config {tmp_path / 'uav-sim-bench.toml'}" in text
    assert (tmp_path / "uav-sim-bench.toml").read_text() == "[uav-sim]\nwidth = 640\n"


def test_a_stack_with_its_own_viz_gets_it_on_a_free_port(tmp_path):
    text = stack._stack_text(ROOT / "deploy" / "fleet.toml", tmp_path, True)
    assert text.count("[services.viz]") == 1
    assert f"run viz --config {tmp_path / 'viz-bench.toml'}" in text
    with pytest.raises(ValueError, match="runs a viz of its own"):
        stack._stack_text(ROOT / "deploy" / "fleet.toml", tmp_path, False)


def test_stages_follow_each_image_by_its_stamp():
    ms = 1_000_000
    seen = {"image": {100 * ms: 103 * ms, 200 * ms: 204 * ms},
            "bearings": {100 * ms: 108 * ms, 200 * ms: 210 * ms, 300 * ms: 309 * ms},
            "force": {100 * ms: 110 * ms}}
    master = {"received": {100 * ms: 111 * ms}, "applied": {100 * ms: 112 * ms}}
    st = arrivals.stages(seen, master)
    assert st["render_and_send"]["n"] == 2 and st["render_and_send"]["max_ms"] == 4.0
    assert st["vision"]["n"] == 2 and st["vision"]["max_ms"] == 6.0    # 300: no image seen
    assert st["estimator_and_send"]["p50_ms"] == 3.0 and st["to_the_hand"]["p50_ms"] == 1.0
    assert st["image_to_applied"]["max_ms"] == 12.0
    assert arrivals.stages({}, {})["vision"]["n"] == 0


def test_the_bench_runs_the_stack_and_writes_its_json(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "activeteleop", "bench", "stack", "--duration", "3", "--json",
         str(tmp_path / "stack.json"), "--out", str(out)], cwd=ROOT, capture_output=True,
        text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    s = json.loads((tmp_path / "stack.json").read_text())
    assert set(s) == {"stack", "duration_s", "viz", "cores", "services", "total", "loops",
                      "rates", "rates_per_vehicle", "paths", "goals", "uav_sim", "stages",
                      "probe", "bus"}
    assert s["bus"] == "tls"
    assert set(s["services"]) == {"uav-sim", "vision", "estimator", "master", "recorder", "viz"}
    for v in s["services"].values():
        assert set(v) == {"cpu_percent_of_core", "rss_mb", "restarts"}
        assert v["cpu_percent_of_core"] > 0 and v["rss_mb"] > 10
    assert set(s["loops"]) >= {"uav-sim", "master"}
    assert set(s["paths"]) == {"image_to_bearings", "image_to_force_at_recorder",
                               "image_to_force", "image_to_applied"}
    assert s["paths"]["image_to_force"]["n"] > 0
    assert s["paths"]["image_to_applied"]["n"] > 0      # the master's own stamps
    assert set(s["stages"]) == set(arrivals.STAGES)
    assert s["stages"]["vision"]["n"] > 0 and s["stages"]["to_the_hand"]["n"] > 0
    assert s["probe"].startswith("SCHED_FIFO") or "refused" in s["probe"]
    assert s["rates"]["uav_state_hz"] > 0
    assert s["rates_per_vehicle"]["uav_state_hz"] == s["rates"]["uav_state_hz"]  # one vehicle
    assert [g["goal"] for g in s["goals"]] == [g[0] for g in stack.GOALS]
    assert "| goal | measured | met |" in done.stdout
    again = subprocess.run([sys.executable, "-m", "activeteleop", "bench", "stack", "--out",
                            str(out)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "holds an earlier run" in again.stderr


def test_the_bench_compares_buses_side_by_side(tmp_path):
    """--bus: each bus a run of its own, then one table (the probe joins each bus)."""
    for bus in ("unix", "tcp-noshm"):
        assert stack.bus_section(bus, tmp_path).startswith("\n[zenoh]\n")
    assert stack.bus_section("tls", tmp_path) == ""
    with pytest.raises(ValueError, match="--bus must be among"):
        stack.bus_section("carrier-pigeon", tmp_path)
    runs = [{"bus": b, "paths": {"image_to_force": {"p50_ms": 10.0, "p99_ms": 15.0},
                                 "image_to_applied": {"p99_ms": 16.0}},
             "loops": {"uav-sim": {"overrun_percent": 0.0}, "master": {"overrun_percent": 0.0}},
             "total": {"cpu_percent_of_machine": 50.0}} for b in ("tls", "unix")]
    table = stack.bus_table(runs).splitlines()
    assert table[2] == "| tls | 10.0 / 15.0 | 16.0 | 0.00 | 0.00 | 50.0 |"
    assert table[3].startswith("| unix |")
