"""`activeteleop chaos --stack sim --duration S --kills N --seed K --out DIR`: fly a stack and
strike it with faults at seeded times (schedule.py), then say what was lost (issue 25).

The stack runs under a Supervisor on a thread, with its recorder, into ``DIR/run``; a monitor
session of the same user follows the estimator's maps, the vehicle's state and the services'
status. The faults:

- ``kill``: SIGKILL of one service; the launcher restarts it. For the estimator: the map's ids
  just before, and those of the new instance's maps within 5 s of its readiness
  (``map_features_kept_fraction``). For the master: the time from the kill to the vehicle's
  first hovering state (``max_time_to_hover_s``; uav-sim hovers 500 ms after its last command).
- ``garbage``: random bytes, truncated payloads and a valid message of another schema on every
  key of the vehicle, and a forged command (a valid one of another instance): every service
  must live on, and count them as drops.
- ``producer``: a second uav-sim told to join the stack (``--stack``): it must exit 2.
- ``join``: a process of another user (``nobody``, through setpriv; root only) given the
  launcher's endpoints and scouting: it must receive nothing (tests/intruder_probe.py's way).

``summary.json``: kills, restarts, max_time_to_hover_s, map_features_kept_fraction,
recording_parts, recording_readable, exceptions (tracebacks in the service logs), their
lines, intrusions_tried, intrusions_refused, every fault with what it measured, and the goals
(kept >= 0.99, no exception, every intrusion refused, hover within 1 s) with met / NO. The
timeline ``chaos_timeline.png`` shows the faults over the map size and the vehicle's speed.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.chaos import metrics
from activeteleop.tools.chaos.schedule import Fault, schedule

KEPT_WINDOW_S = 5.0
HOVER_GOAL_S = 1.0
KEPT_GOAL = 0.99
NOBODY = 65534
PROBE = "intruder_probe"


class Monitor:
    """The campaign's view of the bus: maps (arrival, instance, ids), states (arrival,
    hovering, speed) and the drops the services report."""

    def __init__(self, session, vehicle: str) -> None:
        self.session = session
        self.vehicle = vehicle
        self.lock = threading.Lock()
        self.maps: list[tuple[float, str, frozenset[int]]] = []
        self.states: list[tuple[float, bool, float]] = []
        self.drops: dict[str, int] = {}
        #: the campaign's own garbage, which the monitor hears too: counted, not logged
        quiet = logging.getLogger("activeteleop.chaos.monitor")
        quiet.propagate = False
        quiet.addHandler(logging.NullHandler())
        self.own_drops = codec.DropCounters(logger=quiet)
        decode_map = codec.Decoder(pb.FeatureMap, counters=self.own_drops)
        decode_state = codec.Decoder(pb.UavState, counters=self.own_drops)
        decode_status = codec.Decoder(pb.ServiceStatus, counters=self.own_drops)

        def on_map(sample) -> None:
            msg = decode_map(sample.payload)
            if msg is not None:
                with self.lock:
                    self.maps.append((time.monotonic(), msg.header.instance,
                                      frozenset(int(i) for i in msg.feature_ids)))

        def on_state(sample) -> None:
            msg = decode_state(sample.payload)
            if msg is not None:
                speed = float(np.hypot(msg.velocity_mps.x, msg.velocity_mps.y))
                with self.lock:
                    self.states.append((time.monotonic(),
                                        msg.mode == pb.FLIGHT_MODE_HOVER, speed))

        def on_status(sample) -> None:
            msg = decode_status(sample.payload)
            if msg is not None:
                with self.lock:
                    self.drops[msg.header.source] = int(sum(msg.drops_by_key.values()))

        self.subs = [
            session.declare_subscriber(keys.key(vehicle, "estimator", "map"), on_map),
            session.declare_subscriber(keys.key(vehicle, "uav-sim", "state"), on_state),
            session.declare_subscriber(f"{keys.PREFIX}/{keys.VERSION}/{vehicle}/*/status",
                                       on_status)]

    def last_map(self, before: float) -> tuple[float, str, frozenset[int]] | None:
        with self.lock:
            earlier = [m for m in self.maps if m[0] < before]
        return earlier[-1] if earlier else None

    def maps_between(self, t0: float, t1: float, not_instance: str) -> list[frozenset[int]]:
        with self.lock:
            return [ids for t, inst, ids in self.maps if t0 <= t <= t1 and inst != not_instance]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def _garbage(session, vehicle: str, rng: np.random.Generator) -> int:
    """Random, truncated and wrong-schema payloads on every key of the vehicle's topics, and
    a forged command; the number put."""
    wrong = codec.encode(messages.velocity_command(
        codec.HeaderStamper("chaos").header(time.time_ns()), [1.0, 0.0]))
    wrong_encoding = codec.encoding(pb.VelocityCommand)
    put = 0
    for service, topics in keys.TOPICS.items():
        for topic in topics:
            key = keys.key(vehicle, service, topic)
            for n in (0, 1, 7, 64, 1024):
                session.put(key, rng.bytes(n))
                put += 1
            session.put(key, wrong[: len(wrong) // 2])
            if (service, topic) != ("master", "command"):
                session.put(key, wrong, encoding=wrong_encoding)
            put += 2
    forged = codec.HeaderStamper("master", instance="chaos000")
    for _ in range(50):
        msg = messages.velocity_command(forged.header(time.time_ns()), [5.0, 0.0])
        session.put(keys.key(vehicle, "master", "command"), codec.encode(msg),
                    encoding=codec.encoding(pb.VelocityCommand))
        put += 1
        time.sleep(0.01)
    return put


def _second_producer(stack: str, env: dict[str, str]) -> dict[str, Any]:
    """A second uav-sim told to join the stack: its exit code and its one line."""
    proc = subprocess.Popen([sys.executable, "-m", "activeteleop", "run", "uav-sim", "--stack",
                             stack], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
    line = next((ln for ln in err.splitlines() if ln.startswith("activeteleop run")), "")
    return {"code": proc.returncode, "line": line, "refused": proc.returncode == 2}


def _join_without_credentials(endpoints: list[str], vehicle: str) -> dict[str, Any]:
    """Another user's process (nobody) given the endpoints and scouting: what it got."""
    if os.geteuid() != 0:
        return {"skipped": "not root: another user's process cannot be started"}
    probe = Path(__file__).resolve().parents[2] / "tests" / "intruder_probe.py"
    if not probe.is_file():
        return {"skipped": f"{probe} not found (a checkout's tests/)"}
    env = {k: v for k, v in os.environ.items() if not k.startswith("ACTIVETELEOP_")}
    run = subprocess.run(["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}",
                          "--clear-groups", "--", sys.executable, str(probe), "--seconds",
                          "3", "--vehicle", vehicle, *endpoints], capture_output=True,
                         text=True, timeout=60, cwd="/", env=env)
    try:
        got = json.loads(run.stdout.strip().splitlines()[-1])
    except (IndexError, ValueError):
        return {"error": run.stderr.strip()[-300:], "refused": False}
    got["refused"] = got["samples"] == 0 and got["tokens"] == 0 and got["peers"] == 0
    return got


def run_campaign(stack: str, duration_s: float, kills: int, seed: int, out: Path,
                 progress=sys.stderr) -> dict[str, Any]:
    """The campaign (module docstring); its summary, also written to out/summary.json."""
    import zenoh

    from activeteleop import deploy
    from activeteleop.services.runtime import run_state, zenoh_config
    from activeteleop.tools.launcher.stack import load_stack
    from activeteleop.tools.launcher.supervisor import Supervisor
    from activeteleop.tools.recording import info as mcap_info
    from activeteleop.tools.recording import mcap_io

    spec = load_stack(deploy.stack_path(stack))
    faults = schedule(seed, duration_s, kills, list(spec.order))
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "run"
    if (run_dir / "recording.mcap").exists():
        raise ValueError(f"{run_dir} holds an earlier campaign; give a new --out")
    lines: list[str] = []
    sup = Supervisor(spec, out_dir=run_dir, echo=lines.append, subreaper=False)
    runner = threading.Thread(target=lambda: sup.run(duration_s + 120.0), daemon=True)
    runner.start()
    rng = np.random.default_rng(seed)
    done: list[dict[str, Any]] = []
    monitor = session = None
    try:
        deadline = time.monotonic() + 90
        while [n for n in spec.order if not sup.events_of(n, "ready")]:
            if time.monotonic() > deadline or not runner.is_alive():
                raise RuntimeError("the stack did not get ready:\n" + "\n".join(lines[-20:]))
            time.sleep(0.2)
        record = next(r for r in run_state.live(run_state.run_dir())
                      if r["pid"] == os.getpid() and r["stack"] == spec.name)
        session = zenoh.open(zenoh_config.attached_config(record, "chaos"))
        monitor = Monitor(session, spec.vehicle)
        env = dict(os.environ)
        t0 = time.monotonic()
        print(f"chaos: {len(faults)} faults over {duration_s:g} s (seed {seed})", file=progress,
              flush=True)
        for fault in faults:
            while time.monotonic() - t0 < fault.t_s:
                time.sleep(0.05)
            print(f"chaos: {time.monotonic() - t0:6.1f} s  {fault.kind} {fault.target}",
                  file=progress, flush=True)
            done.append(_strike(fault, sup, monitor, session, spec, record, env, rng))
        while time.monotonic() - t0 < duration_s:
            time.sleep(0.1)
        for entry in done:                      # measured after the fact: all data is in
            _measure(entry, monitor)
    finally:
        if monitor is not None:
            monitor.close()
        if session is not None:
            session.close()
        sup.request_stop("chaos campaign done")
        runner.join(timeout=90)
    files = []
    readable = False
    try:
        files = mcap_io.recording_files(run_dir / "recording.mcap")
        summary_info = mcap_info.info(run_dir / "recording.mcap")
        readable = summary_info["messages"] > 0 and all(
            next(mcap_io.iter_messages([f]), None) is not None for f in files)
    except (OSError, ValueError) as exc:
        print(f"chaos: the recording does not read: {exc}", file=progress)
    summary = summarise(done, sup.restart_counts, files, readable,
                        metrics.tracebacks(run_dir / "logs"))
    summary.update(stack=stack, duration_s=duration_s, seed=seed,
                   stop_reason=sup.stop_reason)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    timeline_plot(out / "chaos_timeline.png", done, monitor, t0 if done else 0.0)
    return summary


def _strike(fault: Fault, sup, monitor: Monitor, session, spec, record, env,
            rng: np.random.Generator) -> dict[str, Any]:
    entry: dict[str, Any] = {**asdict(fault), "t": time.monotonic()}
    if fault.kind == "kill":
        pids = sup.pids.get(fault.target) or []
        entry["ready_before"] = len(sup.events_of(fault.target, "ready"))
        last = monitor.last_map(entry["t"])
        entry["map_before"] = sorted(last[2]) if last else []
        entry["instance_before"] = last[1] if last else ""
        if pids:
            os.kill(pids[-1], signal.SIGKILL)
            entry["pid"] = pids[-1]
        entry["sup"] = sup
    elif fault.kind == "garbage":
        alive = {n: s for n, s in sup.states.items()}
        entry["put"] = _garbage(session, spec.vehicle, rng)
        time.sleep(1.0)
        entry["services_alive"] = sup.states == alive
    elif fault.kind == "producer":
        entry.update(_second_producer(spec.name, env))
    elif fault.kind == "join":
        entry.update(_join_without_credentials(record["endpoints"], spec.vehicle))
    return entry


def _measure(entry: dict[str, Any], monitor: Monitor) -> None:
    """What a kill cost, from what the monitor saw since."""
    sup = entry.pop("sup", None)
    if entry["kind"] != "kill" or sup is None:
        return
    name = entry["target"]
    ready = sup.events_of(name, "ready")
    entry["restarted"] = len(ready) > entry["ready_before"]
    if name == "master":
        with monitor.lock:
            states = [(t, hover) for t, hover, _ in monitor.states]
        entry["time_to_hover_s"] = metrics.time_to_hover(entry["t"], states)
    if name == "estimator" and entry["map_before"]:
        back = ready[entry["ready_before"]:]
        seen: set[int] = set()
        if back:
            ready_t = sup.monotonic_of(back[0])
            entry["restart_s"] = round(ready_t - entry["t"], 3)
            for ids in monitor.maps_between(entry["t"], ready_t + KEPT_WINDOW_S,
                                            entry["instance_before"]):
                seen |= ids
        kept, had = metrics.kept_fraction(entry["map_before"], seen)
        entry.update(map_kept=kept, map_had=had)


def summarise(done: list[dict[str, Any]], restarts: dict[str, int], files: list[Path],
              readable: bool, tracebacks: list[str]) -> dict[str, Any]:
    """The summary's figures and goals (module docstring)."""
    kills = [e for e in done if e["kind"] == "kill"]
    hovers = [e["time_to_hover_s"] for e in kills if e.get("time_to_hover_s") is not None]
    unhovered = [e for e in kills if e["target"] == "master" and e.get("time_to_hover_s") is None]
    had = sum(e.get("map_had", 0) for e in kills)
    kept = sum(e.get("map_kept", 0) for e in kills)
    intrusions = [e for e in done if e["kind"] in ("producer", "join") and "skipped" not in e]
    garbage = [e for e in done if e["kind"] == "garbage"]
    s: dict[str, Any] = {
        "kills": len(kills), "restarts": int(sum(restarts.values())),
        "restarts_by_service": dict(restarts),
        "max_time_to_hover_s": (None if unhovered or not hovers else round(max(hovers), 3)),
        "map_features_kept_fraction": round(kept / had, 4) if had else None,
        "map_features_before_kills": had,
        "recording_parts": len(files), "recording_readable": bool(readable),
        "exceptions": len(tracebacks), "exception_lines": tracebacks,
        "intrusions_tried": len(intrusions),
        "intrusions_refused": sum(1 for e in intrusions if e.get("refused")),
        "garbage_put": sum(e.get("put", 0) for e in garbage),
        "garbage_survived": all(e.get("services_alive") for e in garbage),
        "faults": [{k: v for k, v in e.items() if k != "t"} for e in done],
    }
    s["goals"] = {
        "map_features_kept_fraction >= 0.99": s["map_features_kept_fraction"] is None
        or s["map_features_kept_fraction"] >= KEPT_GOAL,
        "exceptions = 0": s["exceptions"] == 0,
        "every intrusion refused": s["intrusions_refused"] == s["intrusions_tried"],
        "hover within 1 s": s["max_time_to_hover_s"] is None
        or s["max_time_to_hover_s"] <= HOVER_GOAL_S,
        "recording readable": s["recording_readable"],
    }
    return s


def timeline_plot(path: Path, done: list[dict[str, Any]], monitor: Monitor | None,
                  t0: float) -> None:
    """The map's size and the vehicle's speed over the campaign, with the faults."""
    if monitor is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_map, ax_speed) = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    with monitor.lock:
        maps = [(t - t0, len(ids)) for t, _, ids in monitor.maps]
        states = [(t - t0, speed) for t, _, speed in monitor.states[::10]]
    if maps:
        ax_map.step(*zip(*maps, strict=True), where="post", color="tab:blue")
    if states:
        ax_speed.plot(*zip(*states, strict=True), color="tab:green", lw=0.8)
    colours = {"kill": "tab:red", "garbage": "tab:orange", "producer": "tab:purple",
               "join": "tab:brown"}
    for e in done:
        for ax in (ax_map, ax_speed):
            ax.axvline(e["t"] - t0, color=colours[e["kind"]], ls="--", lw=1)
        ax_map.annotate(f"{e['kind']} {e['target']}".strip(), (e["t"] - t0, 0),
                        xycoords=("data", "axes fraction"), rotation=90, va="bottom",
                        ha="right", fontsize=7, color=colours[e["kind"]])
    ax_map.set_ylabel("features in the map")
    ax_speed.set_ylabel("vehicle speed (m/s)")
    ax_speed.set_xlabel("time since the campaign's start (s)")
    ax_map.set_title("fault campaign: the estimator's map and the vehicle through the faults")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(s: dict[str, Any]) -> str:
    """The summary's figures and goals as text."""
    rows = [("kills", s["kills"]), ("restarts", s["restarts"]),
            ("max_time_to_hover_s", s["max_time_to_hover_s"]),
            ("map_features_kept_fraction", s["map_features_kept_fraction"]),
            ("recording_parts", s["recording_parts"]),
            ("recording_readable", s["recording_readable"]), ("exceptions", s["exceptions"]),
            ("intrusions_tried", s["intrusions_tried"]),
            ("intrusions_refused", s["intrusions_refused"]),
            ("garbage_put", s["garbage_put"])]
    out = [f"{name:<28} {value}" for name, value in rows]
    out += [f"goal {name:<40} {'met' if ok else 'NO'}" for name, ok in s["goals"].items()]
    out += [f"exception: {line}" for line in s["exception_lines"]]
    return "\n".join(out)


def main(args) -> int:
    """`activeteleop chaos` (cli.py's arguments)."""
    try:
        s = run_campaign(args.stack, args.duration, args.kills, args.seed, Path(args.out))
    except ValueError as exc:
        print(f"activeteleop chaos: {exc}", file=sys.stderr)
        return 2
    print(table(s))
    print(f"chaos: summary in {Path(args.out) / 'summary.json'}, timeline in "
          f"{Path(args.out) / 'chaos_timeline.png'}")
    return 0 if all(s["goals"].values()) else 1
