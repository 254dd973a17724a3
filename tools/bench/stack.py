"""`activeteleop bench stack`: the live stack's CPU and latency budget on this machine.

Runs a shipped stack (``sim`` by default) with the recorder and, unless ``--no-viz``, a viz
service (any free port) for ``--duration`` seconds after every service is ready, and reports:

- per service: CPU (percent of one core, the service's whole process group, from
  /proc/<pid>/stat between the first and the last sample) and peak RSS (MB);
- per loop: ticks, overruns and their share, from the service's own count at its stop (the
  uav-sim 200 Hz loop, the master 1 kHz loop, the camera's frame ticker), and the rates of
  the topics they publish, from the recording;
- per path, p50 / p99 / max in ms on the bus clock (one host): image -> bearings and image ->
  force at the recorder (arrival minus the image stamp; the recorder runs at nice 10, so its
  own wake-ups are in these), image -> force at the master (its arrival there) and image ->
  applied (the master tick that first applied it), from the master's own stamps in
  MasterState (tools/report/figures.py);
- per stage, by an arrival probe, a process of its own in SCHED_FIFO 41
  (tools/bench/arrivals.py; a fleet's on its first vehicle): render and send, vision,
  estimator and send, to the hand;
- a fleet's stack (deploy/fleet.toml): each uav-sim's loop under its own name and added up,
  and the rates of the tables every vehicle publishes also per vehicle (the bus's over the
  number of simulators), which the telemetry goal reads;
- the goals of the budget and whether each is met.

Printed as tables and written as JSON (``--json F``); the stack's logs, recording and report
stay in ``--out`` (a temporary folder by default). Timings are measured, never asserted.
"""

from __future__ import annotations

import json
import os
import re
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from activeteleop.tools.bench import arrivals
from activeteleop.tools.report import figures as report
from activeteleop.tools.report.figures import fmt, latency_table, percentiles

#: The budget's goals: (name, summary key path, comparison, limit).
GOALS = (
    ("image -> force p99 < 20 ms", ("paths", "image_to_force", "p99_ms"), "<", 20.0),
    ("image -> force applied p99 < 30 ms", ("paths", "image_to_applied", "p99_ms"), "<", 30.0),
    ("uav-sim overruns < 1 %", ("loops", "uav-sim", "overrun_percent"), "<", 1.0),
    ("telemetry at 200 Hz within 2 %", ("rates_per_vehicle", "uav_state_hz"), ">=", 196.0),
    ("master overruns < 0.1 %", ("loops", "master", "overrun_percent"), "<", 0.1),
    ("total CPU < 70 % of the cores", ("total", "cpu_percent_of_machine"), "<", 70.0),
)
#: The bench's paths and the report's latencies they are (tools/report/plot.py).
PATHS = {"image_to_bearings": "image_to_bearings_at_recorder",
         "image_to_force_at_recorder": "image_to_force_at_recorder",
         "image_to_force": "image_to_force_at_master",
         "image_to_applied": "image_to_applied_at_master"}
#: The loop counts the services log when they stop.
_LOOP_LINES = {
    "uav-sim": re.compile(r"stopping after (\d+) ticks \((\d+) overruns\)"),
    "master": re.compile(r"stopping after (\d+) ticks \((\d+) overruns\)"),
    "camera": re.compile(r"published (\d+) images \((\d+) late ticks\)"),
}
#: The command of a stack's own viz service (deploy/fleet.toml runs one).
STACK_VIZ_COMMAND = "{python} -m activeteleop run viz"
VIZ_SERVICE = '''
[services.viz]
command = "{python} -m activeteleop run viz --config {viz_config}"
restart = "on-failure"
max_restarts = 3
'''


# ---- /proc -------------------------------------------------------------------------------

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")


def parse_stat(text: str) -> tuple[int, int, int]:
    """(process group, utime + stime in clock ticks, rss in pages) of a /proc/<pid>/stat."""
    rest = text[text.rindex(")") + 2:].split()       # the name may hold spaces and ')'
    # fields after the name, from 3 (state): pgrp is 5, utime 14, stime 15, rss 24
    return int(rest[5 - 3]), int(rest[14 - 3]) + int(rest[15 - 3]), int(rest[24 - 3])


def group_usage(pgids: set[int]) -> dict[int, tuple[int, int]]:
    """pgid -> (CPU ticks, RSS bytes) summed over the live processes of each group."""
    out = {g: (0, 0) for g in pgids}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as fh:
                pgrp, ticks, rss = parse_stat(fh.read())
        except (OSError, ValueError, IndexError):
            continue                                    # gone meanwhile
        if pgrp in out:
            t, r = out[pgrp]
            out[pgrp] = (t + ticks, r + rss * PAGE_BYTES)
    return out


@dataclass
class CpuMeter:
    """CPU and RSS of each service's process groups between the first and last samples (a
    restarted service has a new group: the CPU of each run is added up)."""

    #: (name, pgid) -> [first t, first ticks, last t, last ticks]
    spans: dict[tuple[str, int], list[float]] = field(default_factory=dict)
    rss_peak: dict[str, int] = field(default_factory=dict)

    def sample(self, groups: dict[str, int], now: float) -> None:
        usage = group_usage(set(groups.values()))
        for name, pgid in groups.items():
            ticks, rss = usage.get(pgid, (0, 0))
            if not ticks and not rss:
                continue
            span = self.spans.setdefault((name, pgid), [now, ticks, now, ticks])
            span[2:] = [now, ticks]
            self.rss_peak[name] = max(self.rss_peak.get(name, 0), rss)

    def cpu_percent(self, name: str) -> float | None:
        """Percent of one core over the sampled interval."""
        spans = [v for (n, _), v in self.spans.items() if n == name]
        if not spans:
            return None
        t0, t1 = min(v[0] for v in spans), max(v[2] for v in spans)
        ticks = sum(v[3] - v[1] for v in spans)
        return 100.0 * ticks / CLOCK_TICKS / (t1 - t0) if t1 > t0 else None


# ---- the run ------------------------------------------------------------------------------

def loop_counts(logs: Path, services: dict[str, str] | None = None
                ) -> dict[str, dict[str, Any]]:
    """The loop counts the services logged at their stop (module doc), by stack service name;
    `services` maps each stack service to the service it runs (default: the loops' own
    names). Several services of one loop (a fleet's uav-sim-1, uav-sim-2, ...) are also added
    up under the loop's name, which the goals read."""
    services = {name: name for name in _LOOP_LINES} if services is None else services
    out: dict[str, dict[str, Any]] = {}
    totals: dict[str, list[int]] = {}
    for name, service in sorted(services.items()):
        pattern = _LOOP_LINES.get(service)
        log = logs / f"{name}.log"
        if pattern is None or not log.exists():
            continue
        found = pattern.findall(log.read_text(errors="replace"))
        if found:
            ticks, overruns = (int(v) for v in found[-1])
            out[name] = _loop_row(ticks, overruns)
            total = totals.setdefault(service, [0, 0, 0])
            total[0] += ticks
            total[1] += overruns
            total[2] += 1
    for service, (ticks, overruns, count) in totals.items():
        if count > 1 or service not in out:
            out[service] = _loop_row(ticks, overruns)
    return out


def _loop_row(ticks: int, overruns: int) -> dict[str, Any]:
    return {"ticks": ticks, "overruns": overruns,
            "overrun_percent": 100.0 * overruns / ticks if ticks else None}


UAV_SIM_COMMAND = "{python} -m activeteleop run uav-sim"


#: The buses `--bus` compares (docs/security.md): the shipped one (mutual TLS on loopback with
#: a CA made for the run), Unix sockets in the run's 0700 folder, plaintext loopback TCP (what
#: every stack had before issue 25), and the last two without Zenoh's shared memory.
BUSES = ("tls", "unix", "tcp", "unix-noshm", "tcp-noshm")


def bus_section(bus: str, out: Path) -> str:
    """The [zenoh] table of a stack on `bus` ("" for the shipped default, tls)."""
    if bus not in BUSES:
        raise ValueError(f"--bus must be among {', '.join(BUSES)}, got {bus!r}")
    if bus == "tls":
        return ""
    own = 'bus = "unix"\n' if bus.startswith("unix") else (
        'listen = ["tcp/127.0.0.1:0"]\nservice_listen = ["tcp/127.0.0.1:0"]\n')
    if not bus.endswith("-noshm"):
        return f"\n[zenoh]\n{own}"
    config = out / "zenoh-noshm.json5"
    config.write_text(json.dumps({"mode": "peer", "scouting": {
        "multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": {"shared_memory": {"enabled": False}}}))
    return f'\n[zenoh]\n{own}config = "{config}"\n'


def _stack_text(stack_path: Path, out: Path, viz: bool, uav_sim: dict[str, Any] | None = None,
                bus: str = "tls") -> str:
    """The stack file's text, with a viz service and the uav-sim settings given (a world of
    more features, larger images) in a settings file of the run, on `bus` (bus_section)."""
    text = stack_path.read_text() + bus_section(bus, out)
    if uav_sim:
        if UAV_SIM_COMMAND + '"' not in text:
            raise ValueError(f"{stack_path.name} runs no plain uav-sim to give settings to")
        config = out / "uav-sim-bench.toml"
        config.write_text("[uav-sim]\n" + "".join(f"{k} = {v!r}\n" for k, v in uav_sim.items()))
        text = text.replace(UAV_SIM_COMMAND + '"', f'{UAV_SIM_COMMAND} --config {config}"')
    own_viz = STACK_VIZ_COMMAND + '"' in text
    if own_viz and not viz:
        raise ValueError(f"{stack_path.name} runs a viz of its own: --no-viz cannot leave it out")
    if viz:
        viz_config = out / "viz-bench.toml"
        viz_config.write_text('[viz]\nport = 0\n')
        if own_viz:     # the stack's own viz, on any free port
            text = text.replace(STACK_VIZ_COMMAND + '"',
                                f'{STACK_VIZ_COMMAND} --config {viz_config}"')
        else:
            text += VIZ_SERVICE.replace("{viz_config}", str(viz_config))
    return text


def run_stack(stack: str, duration_s: float, out: Path, viz: bool = True,
              uav_sim: dict[str, Any] | None = None, ready_timeout_s: float = 60.0,
              progress=sys.stderr, bus: str = "tls") -> dict[str, Any]:
    """Run the stack (module doc) and measure it; returns the summary."""
    from activeteleop import deploy
    from activeteleop.tools.launcher.stack import parse_stack
    from activeteleop.tools.launcher.supervisor import Supervisor
    from activeteleop.tools.report import plot as plot_mcap

    stack_path = deploy.stack_path(stack)
    if (out / "recording.mcap").exists():
        raise ValueError(f"{out} holds an earlier run; give a new folder")
    out.mkdir(parents=True, exist_ok=True)
    spec = parse_stack(_stack_text(stack_path, out, viz, uav_sim, bus), stack_path)
    sup = Supervisor(spec, out_dir=out, echo=lambda _line: None)
    code: list[int] = []
    runner = threading.Thread(target=lambda: code.append(sup.run(None)), daemon=True)
    runner.start()
    meter = CpuMeter()
    probe = None
    try:
        deadline = time.monotonic() + ready_timeout_s

        def waiting() -> list[str]:
            return [name for name in spec.order if not sup.events_of(name, "ready")]

        while time.monotonic() < deadline and waiting():
            if not runner.is_alive():
                raise RuntimeError(f"the stack stopped: {sup.stop_reason}")
            time.sleep(0.2)
        if waiting():
            raise RuntimeError(f"not ready in {ready_timeout_s:.0f} s: {', '.join(waiting())}")
        # a fleet's probe watches its first simulated vehicle (the master's is the fleet's)
        watched = next((sv.vehicle for n, sv in sorted(spec.services.items())
                        if sv.service == "uav-sim"), spec.vehicle)
        probe = open_probe(sup, watched, out / "arrivals.json")
        t_start = time.monotonic()
        next_print = t_start
        while (now := time.monotonic()) < t_start + duration_s:
            groups = {name: pids[-1] for name, pids in sup.pids.items() if pids}
            meter.sample(groups, now)
            if now >= next_print:
                print(f"bench stack: {now - t_start:5.1f} / {duration_s:.0f} s", file=progress,
                      flush=True)
                next_print += 10.0
            time.sleep(0.5)
        meter.sample({name: pids[-1] for name, pids in sup.pids.items() if pids},
                     time.monotonic())
    finally:
        notes = probe.close() if probe is not None else {}
        sup.request_stop("bench done")
        runner.join(timeout=60)
    summary = plot_mcap.plot_recording(out / "recording.mcap", out / "report")
    services = {n: sv.service for n, sv in spec.services.items()}
    loops = loop_counts(out / "logs", services)
    s = measured(stack, duration_s, viz, meter, loops, summary, sup.restart_counts,
                 vehicles=max(1, list(services.values()).count("uav-sim")))
    s["uav_sim"] = dict(uav_sim or {})
    s["bus"] = bus
    if probe is not None:
        times = report.master_force_times(
            report.read_record(out / "report" / report.RECORD_DIR))
        master = {k: dict(zip(times["stamp_ns"].tolist(), times[f"{k}_ns"].tolist(),
                              strict=True)) for k in ("received", "applied")}
        s["stages"] = arrivals.stages(notes, master)
        s["probe"] = probe.realtime
    return s


def open_probe(sup: Any, vehicle: str, notes: Path) -> arrivals.ArrivalProbe | None:
    """The arrival probe on the stack's bus, or None (said on stderr) where the bench cannot
    join it (a stack behind a host router, whose certificates the bench does not hold)."""

    if sup.router is not None:
        print("bench stack: the stack runs behind a host router; no per-stage times",
              file=sys.stderr)
        return None
    env = sup.join_env()
    return arrivals.ArrivalProbe(env,
                                 vehicle, notes)


#: The recording's tables that every vehicle publishes (tools/report/tables.py): their rates
#: on the bus are the vehicles' sum.
PER_VEHICLE_TABLES = ("uav_state", "velocity", "gps", "bearings", "force", "map")


def measured(stack: str, duration_s: float, viz: bool, meter: CpuMeter,
             loops: dict[str, dict[str, Any]], summary: dict[str, Any],
             restarts: dict[str, int], vehicles: int = 1) -> dict[str, Any]:
    """The bench's summary from what the run gave (pure; see the module doc); `vehicles`
    simulated vehicles share the bus (a fleet's), so each one's rates are the bus's over
    that."""
    services = {}
    for name in sorted(meter.rss_peak):
        services[name] = {"cpu_percent_of_core": meter.cpu_percent(name),
                          "rss_mb": meter.rss_peak[name] / 2**20,
                          "restarts": restarts.get(name, 0)}
    cores = os.cpu_count() or 1
    total = sum(s["cpu_percent_of_core"] or 0.0 for s in services.values())
    lat = summary.get("latency", {})
    rates = summary.get("rates", {})
    out = {
        "stack": stack, "duration_s": duration_s, "viz": viz, "cores": cores,
        "services": services,
        "total": {"cpu_percent_of_core": total, "cpu_percent_of_machine": total / cores},
        "loops": loops,
        "rates": {f"{name}_hz": info.get("rate_hz") for name, info in rates.items()},
        "rates_per_vehicle": {f"{name}_hz": rates[name]["rate_hz"] / vehicles
                              for name in PER_VEHICLE_TABLES
                              if rates.get(name, {}).get("rate_hz") is not None},
        "paths": {path: lat.get(key, percentiles([])) for path, key in PATHS.items()},
    }
    out["goals"] = [goal_row(out, *g) for g in GOALS]
    return out


def goal_row(s: dict[str, Any], name: str, path: tuple[str, ...], op: str, limit: float
             ) -> dict[str, Any]:
    value: Any = s
    for part in path:
        value = value.get(part) if isinstance(value, dict) else None
    met = None if value is None else (value < limit if op == "<" else value >= limit)
    return {"goal": name, "measured": value, "met": met}


def tables(s: dict[str, Any]) -> str:
    world = ", ".join(f"{k} {v}" for k, v in s.get("uav_sim", {}).items())
    lines = [f"stack {s['stack']} ({'with' if s['viz'] else 'without'} viz), "
             f"{s['duration_s']:.0f} s, {s['cores']} cores" + (f"; uav-sim {world}" if world
                                                                else ""),
             "", "| service | CPU % of a core | RSS MB | restarts |", "|---|---:|---:|---:|"]
    for name, v in s["services"].items():
        lines.append(f"| {name} | {fmt(v['cpu_percent_of_core'], '.1f')} | "
                     f"{fmt(v['rss_mb'], '.0f')} | {v['restarts']} |")
    t = s["total"]
    lines.append(f"| total | {fmt(t['cpu_percent_of_core'], '.1f')} "
                 f"({fmt(t['cpu_percent_of_machine'], '.1f')} % of the machine) | | |")
    lines += ["", "| loop | ticks | overruns | % |", "|---|---:|---:|---:|"]
    for name, v in s["loops"].items():
        lines.append(f"| {name} | {v['ticks']} | {v['overruns']} | "
                     f"{fmt(v['overrun_percent'], '.2f')} |")
    lines += ["", *latency_table(s["paths"], ".1f")]
    if s.get("stages"):
        lines += ["", f"per stage, by the arrival probe ({s.get('probe')}; "
                  "tools/bench/arrivals.py) and the master's stamps:",
                  *latency_table(s["stages"], ".1f")]
    per_vehicle = s.get("rates_per_vehicle", {})
    lines += ["", "| topic | Hz on the bus | Hz per vehicle |", "|---|---:|---:|"]
    lines += [f"| {name.removesuffix('_hz')} | {fmt(v, '.1f')} | "
              f"{fmt(per_vehicle.get(name), '.1f')} |" for name, v in s["rates"].items()]
    lines += ["", "| goal | measured | met |", "|---|---:|---|"]
    for g in s["goals"]:
        met = {True: "yes", False: "NO", None: "-"}[g["met"]]
        lines.append(f"| {g['goal']} | {fmt(g['measured'], '.2f')} | {met} |")
    return "\n".join(lines)


def world_settings(features: int | None, image: str | None) -> dict[str, Any]:
    """uav-sim settings of --features N (over the explore field's +-70 m when N > 25) and
    --image WxH; ValueError naming the option if bad."""
    out: dict[str, Any] = {}
    if features is not None:
        if features < 1:
            raise ValueError(f"--features must be at least 1, got {features}")
        out["n_features"] = features
        if features > 25:
            out["half_width"] = 70.0
    if image is not None:
        try:
            width, height = (int(v) for v in image.lower().split("x"))
        except ValueError:
            raise ValueError(f"--image must be WIDTHxHEIGHT, e.g. 640x480, got {image!r}") \
                from None
        out.update(width=width, height=height)
    return out


def bus_table(runs: list[dict[str, Any]]) -> str:
    """The buses side by side: the paths, the loops and the CPU of each run (a bus given
    several times, as in unix,tls,tcp,tcp,tls,unix against the machine's drift, once a row)."""
    lines = ["| bus | image -> force p50 / p99 ms | applied p99 ms | uav-sim overruns % | "
             "master overruns % | CPU % of the machine |", "|---|---:|---:|---:|---:|---:|"]
    for s in runs:
        force, applied = s["paths"].get("image_to_force", {}), s["paths"].get(
            "image_to_applied", {})
        lines.append(
            f"| {s['bus']} | {fmt(force.get('p50_ms'), '.1f')} / "
            f"{fmt(force.get('p99_ms'), '.1f')} | {fmt(applied.get('p99_ms'), '.1f')} | "
            f"{fmt(s['loops'].get('uav-sim', {}).get('overrun_percent'), '.2f')} | "
            f"{fmt(s['loops'].get('master', {}).get('overrun_percent'), '.2f')} | "
            f"{fmt(s['total']['cpu_percent_of_machine'], '.1f')} |")
    return "\n".join(lines)


def main(json_path: str | None, duration_s: float | None, stack: str = "sim",
         viz: bool = True, out: str | None = None, features: int | None = None,
         image: str | None = None, buses: str = "tls") -> int:
    folder = Path(out) if out else Path(tempfile.mkdtemp(prefix="bench-stack-"))
    names = [b.strip() for b in buses.split(",") if b.strip()]
    runs = []
    try:
        for bus in names:
            if bus not in BUSES:
                raise ValueError(f"--bus must be among {', '.join(BUSES)}, got {bus!r}")
        for i, bus in enumerate(names):
            run_folder = folder / f"{i + 1}-{bus}" if len(names) > 1 else folder
            runs.append(run_stack(stack, 60.0 if duration_s is None else duration_s,
                                  run_folder, viz=viz, uav_sim=world_settings(features, image),
                                  bus=bus))
            print(f"bench stack: bus {bus} done", file=sys.stderr, flush=True)
    except (FileNotFoundError, ValueError) as exc:     # a stack or folder to fix
        print(f"activeteleop bench stack: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:                         # the stack did not run
        print(f"activeteleop bench stack: {exc}", file=sys.stderr)
        return 1
    for s in runs:
        if len(runs) > 1:
            print(f"\n## bus {s['bus']}\n")
        print(tables(s))
    if len(runs) > 1:
        print("\n" + bus_table(runs))
    print(f"logs, recording and report in {folder}")
    if json_path:
        rows = runs[0] if len(runs) == 1 else {"runs": runs}
        Path(json_path).write_text(json.dumps(rows, indent=2) + "\n")
        print(f"rows written to {json_path}")
    return 0
