"""Benchmark of the end-to-end latency image -> force applied at the master, over Zenoh.

Real processes on 127.0.0.1, one peer session each:

- this process (the "camera"): listens on a free loopback port and publishes, at 30 Hz, a
  synthetic Bearings message of N features (25 or 225, all in view) of a downward camera
  flying east at 1 m/s over a grid of points, stamped with the publish time (``now_ns()``
  just before the put), so the image stamp *is* the moment the frame is published. Before each
  frame it publishes the UAV's velocity samples of the interval (200 Hz, as uav-sim does) and
  a VelocityCommand, so the estimator runs its full per-image path (Alg. 1 + (12));
- the real estimator shell (``python -m activeteleop run estimator``), unchanged;
- a master-side probe process (``--probe``): a ZenohNode subscribed to the estimator's
  AssistiveForce through the same ``ZenohNode.subscribe`` + Decoder path as the master, which
  hands the force to a MasterNode (``receive_force``) exactly as the master shell's `on_force`
  does, and a 1 kHz Periodic loop that steps the MasterNode as the master shell does.

Two figures per frame, both minus the image stamp (one host, one clock, ``time.time_ns``):

- ``recv``: the force decoded in the master-side process (the subscriber callback);
- ``applied``: the end of the first 1 kHz master tick that stepped MasterNode with that force
  (the force is in F_m from that tick on): the figure the target is about.

The first WARMUP_S of frames are discarded; frames whose force never arrives are counted as
lost. Printed, never asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from activeteleop.protocol import keys, messages
from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.bench.rows import write_rows

VEHICLE = "bench"
RATE_HZ = 30.0
VELOCITY_HZ = 200.0
FEATURES = (25, 225)
MEASURE_S = 12.0
WARMUP_S = 1.5
STARTUP_TIMEOUT_S = 30.0
TARGET_P99_MS = 20.0
ALTITUDE_M = 32.0
SPEED_MPS = 1.0


# ---- helpers shared by the bus benchmarks ---------------------------------------------------

def stats_ms(values_ns: Sequence[float]) -> dict[str, float]:
    """p50, p99, max and mean (ms) of durations in ns."""
    if not len(values_ns):
        nan = float("nan")
        return {"p50_ms": nan, "p99_ms": nan, "max_ms": nan, "mean_ms": nan}
    a = np.asarray(values_ns, dtype=np.float64) * 1e-6
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "mean_ms": float(a.mean())}


def listen_endpoint() -> str:
    """A tcp endpoint on a free loopback port."""
    return zenoh_config.resolve_endpoint(f"tcp/{zenoh_config.LOOPBACK}:0")


def child_env(connect: str, vehicle: str = VEHICLE) -> dict[str, str]:
    """The environment the launcher would give a service joining the session at `connect`."""
    env = dict(os.environ)
    env.pop(zenoh_config.ENV_CONFIG, None)
    env.update({zenoh_config.ENV_CONNECT: connect,
                zenoh_config.ENV_LISTEN: f"tcp/{zenoh_config.LOOPBACK}:0",
                zenoh_config.ENV_VEHICLE: vehicle, "ACTIVETELEOP_LOG": "warning"})
    return env


def spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    """`python -m <args>` in its own process group."""
    return subprocess.Popen([sys.executable, "-m", *args], env=env, start_new_session=True)


def stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGTERM the process (group), then SIGKILL if it has not exited within timeout_s."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(2.0)


def wait_alive(session, vehicle: str, services: Sequence[str], procs: Sequence[subprocess.Popen],
               timeout_s: float = STARTUP_TIMEOUT_S) -> None:
    """Block until the liveliness tokens of `services` are seen; RuntimeError on time-out or
    if a process exits."""
    wanted = set(services)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"{p.args} exited with {p.returncode}")
        seen = set()
        for reply in session.liveliness().get(keys.all_liveliness(vehicle), timeout=1.0):
            if reply.ok is not None:
                seen.add(keys.parse_liveliness(str(reply.ok.key_expr))[1])
        if wanted <= seen:
            return
        time.sleep(0.2)
    raise RuntimeError(f"services {sorted(services)} not alive after {timeout_s:.0f} s")


# ---- the master-side probe (run as a separate process) -------------------------------------

def probe_main(out: str) -> int:
    """Master-side process: record (stamp, received, applied) of every AssistiveForce."""
    from activeteleop.services.master.node import MasterConfig, MasterNode
    from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode, now_ns

    node = MasterNode(MasterConfig(rate_hz=1000.0))
    lock = threading.Lock()
    pending: list[tuple[int, int, int]] = []
    records: list[tuple[int, int, int, int]] = []

    def on_force(msg) -> None:
        received = now_ns()
        with lock:
            node.receive_force(messages.vector(msg.f_a_n), messages.seconds(msg.header.stamp_ns))
            pending.append((msg.header.stamp_ns, received, msg.features_in_view))

    zn = ZenohNode("master")
    try:
        zn.subscribe("estimator", "force", on_force)
        zn.ready()
        loop = Periodic(1000.0, zn.stop)
        stamp = now_ns()
        f_h = np.zeros(6)
        while not zn.stop.is_set():
            with lock:
                node.step(messages.seconds(stamp), f_h)
                taken, pending[:] = list(pending), []
            applied = now_ns()
            records.extend((s, r, applied, n) for s, r, n in taken)
            stamp = loop.wait()
    finally:
        zn.close()
        Path(out).write_text(json.dumps({"records": records, "drops": zn.drops.count()}))
    return 0


# ---- the camera side (this process) --------------------------------------------------------

def scene(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) world ENU points on a jittered square grid, heights in [0, 10] m."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    g = (np.arange(side) - (side - 1) / 2.0) * (36.0 / max(side - 1, 1))
    xy = np.array(np.meshgrid(g, g)).reshape(2, -1).T[:n] + rng.uniform(-0.5, 0.5, (n, 2))
    return np.column_stack([xy, rng.uniform(0.0, 10.0, n)])


def bearings_of(points: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """Unit bearings in the camera frame (x east, y south, z down) of a downward camera."""
    d = points - camera
    s = np.column_stack([d[:, 0], -d[:, 1], -d[:, 2]])
    return s / np.linalg.norm(s, axis=1, keepdims=True)


def run_size(n: int, measure_s: float) -> dict[str, float | int]:
    import zenoh

    from activeteleop.services.runtime.zenoh_node import Periodic, Publisher, now_ns

    endpoint = listen_endpoint()
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    procs: list[subprocess.Popen] = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-latency-"))
    out = tmp / "probe.json"
    try:
        env = child_env(endpoint)
        procs.append(spawn(["activeteleop", "run", "estimator"], env))
        procs.append(spawn(["activeteleop.tools.bench.latency", "--probe", str(out)], env))
        bearings_pub = Publisher(session, keys.key(VEHICLE, "vision", "bearings"), "vision")
        velocity_pub = Publisher(session, keys.key(VEHICLE, "uav-sim", "velocity"), "uav-sim")
        command_pub = Publisher(session, keys.key(VEHICLE, "master", "command"), "master")
        wait_alive(session, VEHICLE, ("estimator", "master"), procs)
        time.sleep(0.5)  # let gossip finish the estimator <-> probe link
        points = scene(n)
        ids = np.arange(n)
        velocity = np.array([SPEED_MPS, 0.0, 0.0])
        loop = Periodic(RATE_HZ)
        t_start = now_ns()
        last_velocity = t_start
        sent: list[int] = []
        frame = 0
        while True:
            t = now_ns()
            if t - t_start > (WARMUP_S + measure_s) * 1e9:
                break
            v_step = int(1e9 / VELOCITY_HZ)  # velocity samples of the interval, 200 Hz
            while last_velocity + v_step <= t:
                last_velocity += v_step
                velocity_pub.put(messages.velocity_measurement(
                    velocity_pub.header(last_velocity), velocity, 0.01))
            command_pub.put(messages.velocity_command(command_pub.header(t), velocity[:2]))
            camera = np.array([SPEED_MPS * (t - t_start) * 1e-9 - 5.0, 0.0, ALTITUDE_M])
            s = bearings_of(points, camera)
            stamp = now_ns()  # the image stamp is the publish time
            bearings_pub.put(messages.bearings(bearings_pub.header(stamp), ids, s,
                                               image_seq=frame))
            if stamp - t_start >= WARMUP_S * 1e9:
                sent.append(stamp)
            frame += 1
            loop.wait()
        time.sleep(0.5)  # the last forces in flight
    finally:
        for p in reversed(procs):
            stop(p)
        session.close()
    data = json.loads(out.read_text()) if out.exists() else {"records": [], "drops": -1}
    shutil.rmtree(tmp, ignore_errors=True)
    by_stamp = {r[0]: r for r in data["records"]}
    got = [by_stamp[s] for s in sent if s in by_stamp]
    row: dict[str, float | int] = {"features": n, "rate_hz": RATE_HZ, "frames": len(sent),
                                   "lost": len(sent) - len(got)}
    recv = stats_ms([r[1] - r[0] for r in got])
    applied = stats_ms([r[2] - r[0] for r in got])
    row.update({f"recv_{k}": v for k, v in recv.items()})
    row.update(applied)  # p50_ms, p99_ms, ...: image published -> force applied at the master
    row["features_in_view"] = int(np.median([r[3] for r in got])) if got else 0
    row["probe_drops"] = data["drops"]
    return row


def format_table(rows: list[dict]) -> str:
    lines = [f"{'features':>8} {'frames':>6} {'lost':>4} {'recv_p50_ms':>11} {'recv_p99_ms':>11} "
             f"{'p50_ms':>7} {'p99_ms':>7} {'max_ms':>7}"]
    for r in rows:
        lines.append(f"{r['features']:>8d} {r['frames']:>6d} {r['lost']:>4d} "
                     f"{r['recv_p50_ms']:>11.2f} {r['recv_p99_ms']:>11.2f} {r['p50_ms']:>7.2f} "
                     f"{r['p99_ms']:>7.2f} {r['max_ms']:>7.2f}")
    return "\n".join(lines)


def main(json_path: str | None = None, features: Sequence[int] = FEATURES,
         measure_s: float = MEASURE_S) -> int:
    rows = [run_size(n, measure_s) for n in features]
    print(f"image published -> force applied at the master, {RATE_HZ:.0f} Hz Bearings, "
          f"{measure_s:.0f} s per size after {WARMUP_S} s warm-up")
    print(format_table(rows))
    print("path: synthetic Bearings (stamp = publish time) -> real estimator shell -> "
          "AssistiveForce -> master-side process (ZenohNode.subscribe + Decoder, "
          "MasterNode.receive_force); recv_*: decoded there; p50/p99/max: end of the first "
          "1 kHz MasterNode tick using it. Vision (detection) is not in this path.")
    print(f"processes on 127.0.0.1, one Zenoh peer each; {os.cpu_count()} CPUs, shared")
    for r in rows:
        verdict = "met" if r["p99_ms"] < TARGET_P99_MS else "NOT met"
        print(f"target p99 < {TARGET_P99_MS:.0f} ms at {r['features']} features: "
              f"{r['p99_ms']:.2f} ms, {verdict}")
    write_rows(json_path, rows)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--probe", required=True, help="master-side probe: write records here")
    sys.exit(probe_main(parser.parse_args().probe))
