"""`activeteleop demo netns`: the ground station and the vehicle on two hosts, network
namespaces joined by a veth pair (tools/hosts/netns.py), each host with its router and stack
(deploy/ground.toml, deploy/vehicle.toml) over mutual TLS with the access control of
protocol/access.py. Rogues try to fly, arm and read the vehicle from both hosts; probes log
what each host receives; optionally the link is shaped (tbf) and cut. Everything it creates is
removed at exit, also after SIGINT.

Writes in --out: pki/ (this run's CA and certificates, other-ca/ for the rogue), ground/ and
vehicle/ (the launchers' logs, the ground's recording), the probes' JSON lines, rogues.json
and summary.json:

- commands received at the vehicle (Hz), forces received at the ground (Hz);
- image -> force at the ground, p50/p99 (ms): a force's arrival minus its image's stamp;
- command age at the vehicle, p50/p99 (ms);
- rogue attempts and deliveries (commands and arms that reached the vehicle, samples read),
  from the ground's host at the vehicle's listener and at each host's own router;
- with --vehicle px4: the bridge's report (armed while the rogues tried, the modes around
  the cut link, its events); the ground arms, takes off and engages as an operator would;
- with --cut-at S: the link cut at S for --cut-for seconds, the time until the UAV hovers
  (speed < 0.05 m/s) and until the ground's force is zero, and whether the UAV moved again
  without a fresh command.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

from activeteleop.deploy import stack_path
from activeteleop.tools.hosts import pki
from activeteleop.tools.hosts.netns import ADDRESSES, NetnsError, TwoHosts

VEHICLE = "uav1"
GROUND_ID = "uav1-ground"            # the ground's vehicle id behind the link relay
LINK_PORT = 7447
LOCAL_PORT = 7448
VEHICLE_KEYS = ("master/command", "operator/vehicle-command", "uav-sim/state")
GROUND_KEYS = ("estimator/force", "master/state", "uav-sim/state", "uav-sim/camera/image",
               "preview/image")
HOVER_MPS = 0.05
#: What the link relay carries when the link is impaired: up on the ground's host, down on
#: the vehicle's (each relay puts only what its host's role may put).
RELAY_UP = ("master/*", "operator/*")
RELAY_DOWN = ("estimator/*", "uav-sim/state", "uav-sim/gps", "uav-sim/camera/calibration",
              "uav-sim/truth", "vision/bearings", "mavlink-bridge/vehicle", "preview/image")


def impaired(args: argparse.Namespace) -> bool:
    return bool(args.delay_ms or args.jitter_ms or args.loss)


def client_env(role: str, pki_dir: Path, vehicle: str) -> dict[str, str]:
    """The environment of a client of a host's router (as the launcher gives its services)."""
    return dict(os.environ, ACTIVETELEOP_ZENOH_ROUTER=f"tls/127.0.0.1:{LOCAL_PORT}",
                ACTIVETELEOP_ROLE=role, ACTIVETELEOP_PKI=str(pki_dir),
                ACTIVETELEOP_VEHICLE=vehicle, PYTHONUNBUFFERED="1")


def start_relays(hosts: TwoHosts, pki_dir: Path, args: argparse.Namespace, out: Path) -> list:
    """The project's link relay (services/link) between the ground's vehicle id and the
    vehicle's, split at the link: half the round trip, jitter and loss each way."""
    procs = []
    for role, up, down in (("ground", RELAY_UP, ()), ("vehicle", (), RELAY_DOWN)):
        config = out / f"link-{role}.toml"
        config.write_text("[link]\n" + "\n".join([
            f'ground = "{GROUND_ID}"', f"up = {json.dumps(list(up))}",
            f"down = {json.dumps(list(down))}", f"delay_ms = {args.delay_ms:g}",
            f"jitter_ms = {args.jitter_ms:g}", f"loss = {args.loss:g}",
            f"seed = {1 if role == 'ground' else 2}"]) + "\n")
        procs.append(hosts.popen(role, [sys.executable, "-m", "activeteleop", "run", "link",
                                        "--config", str(config)],
                                 env=client_env(role, pki_dir, VEHICLE),
                                 stdout=open(out / f"link-{role}.log", "w"), stderr=-2))  # noqa: SIM115
    return procs


def make_pki(out: Path) -> Path:
    """This run's CA and the certificates of both hosts, a rogue role and another CA."""
    d = out / "pki"
    pki.init(d)
    for role in ("ground", "vehicle"):
        pki.issue(d, role, ips=["127.0.0.1", ADDRESSES[role]])
    pki.issue(d, "vision", ips=["127.0.0.1", ADDRESSES["ground"]])
    other = out / "other-ca"
    pki.init(other)
    pki.issue(other, "ground", ips=["127.0.0.1", ADDRESSES["ground"]])
    return d


def read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    lines = []
    for text in path.read_text(encoding="utf-8").splitlines():
        try:
            lines.append(json.loads(text))
        except json.JSONDecodeError:
            continue                      # the last line of a probe stopped mid-write
    return lines


def percentiles(values: list[float]) -> dict:
    if not values:
        return {"n": 0, "p50": None, "p99": None}
    a = np.asarray(values)
    return {"n": int(a.size), "p50": round(float(np.percentile(a, 50)), 2),
            "p99": round(float(np.percentile(a, 99)), 2)}


def rate_hz(samples: list[dict], t0: float, t1: float) -> float:
    inside = [s for s in samples if t0 <= s["t"] / 1e9 <= t1]
    return round(len(inside) / max(t1 - t0, 1e-9), 1)


def first_time(samples: list[dict], after: float, condition) -> float | None:
    """Seconds after `after` until a sample meets `condition` and every later one too."""
    later = [s for s in samples if s["t"] / 1e9 >= after]
    for i, s in enumerate(later):
        if all(condition(x) for x in later[i:i + 20]):
            return round(s["t"] / 1e9 - after, 3)
    return None


def speed(sample: dict) -> float:
    return float(np.hypot(*sample["v"]))


def summarise(out: Path, t_flow: float, t_end: float, rogues: list[dict],
              cut: tuple[float, float] | None) -> dict:
    at_vehicle = read_jsonl(out / "vehicle-probe.jsonl")
    at_ground = read_jsonl(out / "ground-probe.jsonl")
    commands = [s for s in at_vehicle if s["key"] == "master/command"
                and s["source"] == "master"]
    forces = [s for s in at_ground if s["key"] == "estimator/force"]
    previews = [s for s in at_ground if s["key"] == "preview/image"]
    window = (t_flow, cut[0] if cut else t_end)
    steady = [s for s in forces if window[0] <= s["t"] / 1e9 <= window[1]]
    steady_cmds = [s for s in commands if window[0] <= s["t"] / 1e9 <= window[1]]
    summary: dict = {
        "window_s": round(window[1] - window[0], 1),
        "commands_at_vehicle_hz": rate_hz(commands, *window),
        "forces_at_ground_hz": rate_hz(forces, *window),
        "image_to_force_at_ground_ms": percentiles(
            [(s["t"] - s["stamp"]) / 1e6 for s in steady]),
        "command_age_at_vehicle_ms": percentiles(
            [(s["t"] - s["stamp"]) / 1e6 for s in steady_cmds]),
        "raw_images_at_ground": sum(s["key"] == "uav-sim/camera/image" for s in at_ground),
        "previews_at_ground_hz": rate_hz(previews, *window),
        "preview_kbit_per_s": round(sum(s["bytes"] for s in previews
                                        if window[0] <= s["t"] / 1e9 <= window[1])
                                    * 8e-3 / max(window[1] - window[0], 1e-9), 1),
        "rogues": rogue_table(rogues, at_vehicle),
        "clock_offset_vehicle_minus_ground": next(
            ({k: s[k] for k in ("offset_ms", "round_trip_ms", "answers")}
             for s in at_ground if s["key"] == "clock"), None),
    }
    statuses = [s for s in at_vehicle if s["key"] == "mavlink-bridge/vehicle"]
    if statuses:
        summary["autopilot"] = autopilot_summary(statuses, rogues, cut)
    if cut is not None:
        t_cut, t_back = cut
        uav = [s for s in at_vehicle if s["key"] == "uav-sim/state"]
        master = [s for s in at_ground if s["key"] == "master/state"]
        after_back = [s for s in uav if s["t"] / 1e9 >= t_back]
        moved_again = next((s for s in after_back if speed(s) > 0.5), None)
        summary["link_cut"] = {
            "at_s": round(t_cut - t_flow, 1), "for_s": round(t_back - t_cut, 1),
            "uav_speed_before_mps": round(float(np.median(
                [speed(s) for s in uav if t_cut - 2 <= s["t"] / 1e9 < t_cut] or [0.0])), 2),
            "hover_commanded_after_s": first_time(uav, t_cut, lambda s: s["hover"]),
            "hover_after_s": first_time(uav, t_cut, lambda s: speed(s) < HOVER_MPS),
            "ground_force_zero_after_s": first_time(
                master, t_cut, lambda s: not s["fresh"] and abs(s["f_m"][0]) < 1e-9
                and abs(s["f_m"][1]) < 1e-9),
            "commands_again_after_s": first_time(
                commands, t_back, lambda s: True),
            "uav_moved_again_after_s": (None if moved_again is None
                                        else round(moved_again["t"] / 1e9 - t_back, 3)),
        }
    return summary


def autopilot_summary(statuses: list[dict], rogues: list[dict], cut) -> dict:
    """What the bridge reported: armed while only the rogues spoke, the modes around the cut
    link, its events."""
    window = [r["window"] for r in rogues if "window" in r and r["kind"] != "ground-local"]
    t0 = min((w[0] for w in window), default=None)
    t1 = max((w[1] for w in window), default=None)
    stolen = [r["window"][0] for r in rogues if r["kind"] == "ground-local" and "window" in r]
    until = min([t1 + 1.0, *stolen]) if t1 is not None else None
    during = [s for s in statuses if t0 is not None and t0 <= s["t"] / 1e9 <= until]
    events = list(dict.fromkeys(s["event"] for s in statuses if s["event"]))
    out = {"armed_while_rogues_tried": any(s["armed"] for s in during),
           "statuses_while_rogues_tried": len(during), "events": events[-12:]}
    if cut is not None:
        t_cut, t_back = cut
        # the newest status of the run after the link came back (the link takes a while to
        # reconnect under load, so a fixed settling time could leave none)
        after = [s for s in statuses if s["t"] / 1e9 > t_back]
        out["mode_before_cut"] = next((s["mode"] for s in reversed(statuses)
                                       if s["t"] / 1e9 < t_cut), None)
        out["mode_after_link_back"] = after[-1]["mode"] if after else None
    return out


def rogue_table(rogues: list[dict], at_vehicle: list[dict]) -> dict:
    """Attempts and deliveries of the rogues without valid credentials, and apart from them
    the stolen ground key (which may do what the ground may, and no more)."""
    delivered: dict[str, int] = {}
    for s in at_vehicle:
        if s["source"].startswith("rogue-"):
            name = s["source"].removeprefix("rogue-")
            delivered[name] = delivered.get(name, 0) + 1
    rows = [{"kind": r["kind"], "from": r["from"], "session": r["opened"], "sent": r["sent"],
             "delivered": delivered.get(f"{r['kind']}@{r['from']}", 0),
             "read": r["received"]} for r in rogues]
    unauthorised = [r for r in rows if r["kind"] != "ground-local"]
    return {
        "attempts": len(unauthorised),
        "sessions_opened": sum(r["session"] for r in unauthorised),
        "commands_sent": sum(r["sent"] for r in unauthorised),
        "commands_delivered": sum(r["delivered"] for r in unauthorised),
        "samples_read": sum(sum(r["read"].values()) for r in unauthorised),
        "stolen_ground_key": next((r for r in rows if r["kind"] == "ground-local"), None),
        "by_attempt": rows,
    }


def start_probe(hosts: TwoHosts, role: str, pki_dir: Path, keys: tuple[str, ...],
                seconds: float, out: Path, vehicle: str = VEHICLE):
    argv = [sys.executable, "-m", "activeteleop.tools.hosts.probe", "listen", "--role", role,
            "--pki", str(pki_dir), "--router", f"tls/127.0.0.1:{LOCAL_PORT}",
            "--seconds", f"{seconds:g}", "--out", str(out), "--vehicle", vehicle]
    for key in keys:
        argv += ["--key", key]
    return hosts.popen(role, argv, stdout=open(os.devnull, "w"))  # noqa: SIM115


def run_rogues(hosts: TwoHosts, pki_dir: Path, seconds: float, say) -> list[dict]:
    """Each rogue from the ground's host at the vehicle's link listener (from "ground"), on
    the vehicle's host at its router's loopback listener ("vehicle"), and on the ground's
    host at its own router's ("ground-router"); then, alone, the ground's stolen key on the
    vehicle's host."""
    attempts = []
    vehicle_link = f"tls/{ADDRESSES['vehicle']}:{LINK_PORT}"
    local = f"tls/127.0.0.1:{LOCAL_PORT}"
    ground_local = f"tls/127.0.0.1:{LOCAL_PORT}"
    kinds = ("plain", "no-certificate", "other-ca", "vision")
    unauthorised = ([("ground", k, vehicle_link) for k in kinds]
                    + [("vehicle", k, local) for k in kinds]
                    + [("ground-router", k, ground_local) for k in kinds])
    # the stolen ground key last, on its own: it may do what the ground may
    for plan in (unauthorised, [("vehicle", "ground-local", local)]):
        attempts += _rogue_batch(hosts, pki_dir, seconds, plan, say)
    return attempts


def _rogue_batch(hosts: TwoHosts, pki_dir: Path, seconds: float, plan, say) -> list[dict]:
    attempts = []
    procs = []
    t_start = time.time()
    for where, kind, endpoint in plan:
        host = "ground" if where == "ground-router" else where
        argv = [sys.executable, "-m", "activeteleop.tools.hosts.probe", "rogue", "--kind", kind,
                "--pki", str(pki_dir), "--connect", endpoint, "--seconds", f"{seconds:g}",
                "--name", f"{kind}@{where}"]
        procs.append((where, kind, endpoint, hosts.popen(host, argv, stdout=-1, stderr=-1)))
    for host, kind, endpoint, proc in procs:
        try:
            stdout, _ = proc.communicate(timeout=seconds + 30)
            result = json.loads(stdout.decode().strip().splitlines()[-1])
        except Exception as exc:  # a rogue that crashed or hung is reported, not fatal
            result = {"kind": kind, "opened": False, "sent": 0, "received": {},
                      "error": f"probe failed: {exc}"}
        result["from"] = host
        result["window"] = (t_start, time.time())
        attempts.append(result)
        say(f"rogue {kind} from the {host} host at {endpoint}: "
            f"{'session opened' if result['opened'] else 'refused'}, read "
            f"{sum(result['received'].values())} samples")
    return attempts


def link_latency(hosts: TwoHosts, pki_dir: Path, rounds: int, say) -> dict:
    """Round trips ground -> vehicle -> ground over plain TCP and mutual TLS in the same run
    (interleaved blocks), for a command-sized and an image-sized payload."""
    vehicle = ADDRESSES["vehicle"]
    endpoints = {"tcp": f"tcp/{vehicle}:7450", "tls": f"tls/{vehicle}:7451"}
    probe = [sys.executable, "-m", "activeteleop.tools.hosts.probe"]
    echo = hosts.popen("vehicle", [*probe, "echo", "--pki", str(pki_dir), "--seconds", "120",
                                   *[a for e in endpoints.values() for a in ("--listen", e)]],
                       stdout=open(os.devnull, "w"))  # noqa: SIM115
    out: dict = {}
    try:
        for size in (64, 30_000):
            connect = [a for e in endpoints.values() for a in ("--connect", e)]
            done = hosts.run("ground", [*probe, "ping", "--pki", str(pki_dir), "--size",
                                        str(size), "--rounds", str(rounds), *connect],
                             timeout=120)
            try:
                times = json.loads(done.stdout.strip().splitlines()[-1])
            except (IndexError, json.JSONDecodeError):
                say(f"link latency ({size} B) failed: {done.stderr[-500:]}")
                continue
            out[f"{size}_bytes"] = {name: percentiles(times[e]) for name, e in endpoints.items()}
            row = out[f"{size}_bytes"]
            say(f"round trip of {size} B: tcp p50 {row['tcp']['p50']} ms, tls p50 "
                f"{row['tls']['p50']} ms")
    finally:
        hosts.stop(echo)
    return out


def main(args: argparse.Namespace) -> int:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)

    def say(text: str) -> None:
        print(f"[demo netns] {text}", flush=True)

    def interrupted(signum, frame):  # SIGTERM as SIGINT: the finally clauses clean up
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, interrupted)
    pki_dir = make_pki(out)
    cut = None
    try:
        with TwoHosts("at") as hosts:
            say(f"hosts {hosts.names['ground']} ({ADDRESSES['ground']}) and "
                f"{hosts.names['vehicle']} ({ADDRESSES['vehicle']}), veth {hosts.veth}")
            if args.rate:
                hosts.shape(args.rate)
                say(f"link shaped to {args.rate} each way (tbf)")
            latency = link_latency(hosts, pki_dir, args.latency_rounds, say) \
                if args.latency_rounds else {}
            env = dict(os.environ, ACTIVETELEOP_PKI=str(pki_dir), PYTHONUNBUFFERED="1")
            total = args.duration + 25.0
            up = [sys.executable, "-m", "activeteleop", "up"]
            stack = "vehicle-px4" if args.vehicle == "px4" else "vehicle"
            vehicle = hosts.popen("vehicle", [*up, str(stack_path(stack)), "--out",
                                              str(out / "vehicle"), "--duration", f"{total:g}"],
                                  env=env, stdout=open(out / "vehicle.log", "w"),  # noqa: SIM115
                                  stderr=-2)
            ground_env = dict(env, ACTIVETELEOP_LINK_CONNECT=(
                f"tls/{ADDRESSES['vehicle']}:{LINK_PORT}"))
            ground_id = GROUND_ID if impaired(args) else VEHICLE
            relays = start_relays(hosts, pki_dir, args, out) if impaired(args) else []
            if relays:
                say(f"link relay: round trip {args.delay_ms:g} ms, jitter {args.jitter_ms:g} "
                    f"ms, loss {100 * args.loss:g} % (the ground runs as {GROUND_ID})")
            ground = hosts.popen("ground", [*up, str(ground_stack(out, ground_id)), "--out",
                                            str(out / "ground"), "--duration", f"{total:g}"],
                                 env=ground_env, stdout=open(out / "ground.log", "w"),  # noqa: SIM115
                                 stderr=-2)
            vehicle_keys = VEHICLE_KEYS + (("mavlink-bridge/vehicle",) if args.vehicle == "px4"
                                           else ())
            probes = [start_probe(hosts, "vehicle", pki_dir, vehicle_keys, total,
                                  out / "vehicle-probe.jsonl"),
                      start_probe(hosts, "ground", pki_dir, GROUND_KEYS, total,
                                  out / "ground-probe.jsonl", ground_id)]
            say(f"stacks starting (logs in {out}/vehicle.log, ground.log)")
            if args.vehicle == "px4":
                if not wait_for(out / "vehicle-probe.jsonl", "mavlink-bridge/vehicle",
                                lambda s: s["connected"], 60.0):
                    say("the bridge never heard the autopilot within 60 s: see the logs")
                    return 1
                rogues = attack(hosts, pki_dir, args.rogue_seconds, out, say)
                if not fly_px4(hosts, pki_dir, out, ground_id, say):
                    return 1
            t_flow = wait_for_forces(out / "ground-probe.jsonl", 60.0)
            if t_flow is None:
                say("no force reached the ground within 60 s: see the logs")
                return 1
            if args.vehicle != "px4":
                rogues = attack(hosts, pki_dir, args.rogue_seconds, out, say)
            t_cut = t_flow + args.cut_at if args.cut_at is not None else None
            end = t_flow + args.duration
            while time.time() < end:
                if t_cut is not None and cut is None and time.time() >= t_cut:
                    hosts.cut()
                    say(f"link cut for {args.cut_for:g} s")
                    time.sleep(args.cut_for)
                    hosts.restore()
                    cut = (t_cut, time.time())
                    say("link restored")
                time.sleep(0.1)
            t_end = time.time()
            for proc in (*probes, *relays, ground, vehicle):
                hosts.stop(proc, timeout_s=15.0)
    except KeyboardInterrupt:
        say("interrupted: the namespaces and processes are removed")
        return 130
    except NetnsError as exc:
        say(f"cannot make the hosts: {exc}")
        return 2
    summary = summarise(out, t_flow, t_end, rogues, cut)
    summary["link_round_trip_ms"] = latency
    summary["link"] = {"rate": args.rate, "relay_round_trip_ms": args.delay_ms,
                       "relay_jitter_ms": args.jitter_ms, "relay_loss": args.loss}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0


def attack(hosts: TwoHosts, pki_dir: Path, seconds: float, out: Path, say) -> list[dict]:
    say(f"rogues try for {seconds:g} s from both hosts")
    rogues = run_rogues(hosts, pki_dir, seconds, say)
    (out / "rogues.json").write_text(json.dumps(rogues, indent=2) + "\n")
    return rogues


def wait_for(path: Path, key: str, condition, timeout_s: float) -> dict | None:
    """The first sample of `key` in a probe's log that meets `condition`, waiting for it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for s in read_jsonl(path):
            if s["key"] == key and condition(s):
                return s
        time.sleep(0.2)
    return None


def ground_stack(out: Path, ground_id: str) -> Path:
    """deploy/ground.toml, run under the ground's own vehicle id behind the link relay."""
    path = stack_path("ground")
    if ground_id == VEHICLE:
        return path
    text = path.read_text(encoding="utf-8").replace(f'vehicle = "{VEHICLE}"',
                                                    f'vehicle = "{ground_id}"', 1)
    copy = out / "ground.toml"
    copy.write_text(text, encoding="utf-8")
    return copy


def operator(hosts: TwoHosts, pki_dir: Path, action: str, ground_id: str, say) -> None:
    """`activeteleop vehicle ACTION` on the ground host, a client of its router."""
    env = client_env("ground", pki_dir, ground_id)
    extra = ["--altitude", "32"] if action == "takeoff" else []
    done = hosts.run("ground", [sys.executable, "-m", "activeteleop", "vehicle", action,
                                *extra, "--wait", "1"], env=env, timeout=60)
    events = [line.strip() for line in done.stdout.splitlines() if "vehicle:" in line]
    say(f"ground: vehicle {action}" + (f" -> {events[-1]}" if events else ""))


def fly_px4(hosts: TwoHosts, pki_dir: Path, out: Path, ground_id: str, say) -> bool:
    """Arm, take off and engage from the ground, as its operator would."""
    probe = out / "vehicle-probe.jsonl"
    start = time.time_ns()
    for action, key, condition, timeout_s in (
            ("arm", "mavlink-bridge/vehicle", lambda s: s["armed"], 15.0),
            ("takeoff", "uav-sim/state", lambda s: s.get("z", 0.0) > 31.0, 40.0),
            ("engage", "mavlink-bridge/vehicle", lambda s: s["mode"] == "OFFBOARD", 20.0)):
        operator(hosts, pki_dir, action, ground_id, say)
        if wait_for(probe, key, lambda s, c=condition: s["t"] > start and c(s),
                    timeout_s) is None:
            say(f"{action} did not take effect within {timeout_s:g} s: see the logs")
            return False
    return True


def wait_for_forces(path: Path, timeout_s: float) -> float | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(s["key"] == "estimator/force" for s in read_jsonl(path)):
            return time.time()
        time.sleep(0.5)
    return None
