"""The `link` relay as a process, and deploy/sim-delay.toml: the sim stack with the master
behind an impaired link and its energy tank on."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.launcher.stack import load_stack
from activeteleop.tools.launcher.supervisor import Supervisor

ROOT = Path(__file__).resolve().parents[1]


def _wait(predicate, timeout_s: float):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def test_the_relay_delays_drops_and_keeps_the_bytes_both_ways(tmp_path):
    endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    config = tmp_path / "link.toml"
    config.write_text('[link]\nground = "g1"\ndelay_ms = 300.0\njitter_ms = 20.0\nloss = 0.1\n'
                      'down = ["estimator/force"]\n')
    env = dict(os.environ, **{zenoh_config.ENV_CONNECT: endpoint,
                              zenoh_config.ENV_LISTEN: "tcp/127.0.0.1:0",
                              zenoh_config.ENV_VEHICLE: "v1", "ACTIVETELEOP_LOG": "warning"})
    env.pop(zenoh_config.ENV_CONFIG, None)
    proc = subprocess.Popen([sys.executable, "-m", "activeteleop", "run", "link", "--config",
                             str(config)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    got: dict[str, list[tuple[float, bytes]]] = {"up": [], "down": [], "other": []}
    lock = threading.Lock()

    def collect(name):
        def on_sample(sample):
            with lock:
                got[name].append((time.monotonic(), sample.payload.to_bytes()))
        return on_sample

    subs = [session.declare_subscriber("activeteleop/v1/v1/master/command", collect("up")),
            session.declare_subscriber("activeteleop/v1/g1/estimator/force", collect("down")),
            session.declare_subscriber("activeteleop/v1/v1/vision/bearings", collect("other"))]
    try:
        assert _wait(lambda: list(session.liveliness().get(keys.liveliness_key("v1", "link"),
                                                           timeout=0.5)), 20.0)
        time.sleep(0.5)
        sent: dict[bytes, float] = {}
        st = codec.HeaderStamper("test")
        for i in range(200):
            up = codec.encode(messages.velocity_command(st.header(time.time_ns()), [i, 0.0]))
            down = codec.encode(messages.assistive_force(st.header(time.time_ns()), [i, 0.0],
                                                         [0.0, 0.0], 1))
            sent[up] = sent[down] = time.monotonic()
            session.put("activeteleop/v1/g1/master/command", up)
            session.put("activeteleop/v1/v1/estimator/force", down)
            # never forwarded: not in the up patterns
            session.put("activeteleop/v1/g1/vision/bearings", b"not relayed")
            time.sleep(0.005)
        time.sleep(1.0)
    finally:
        for sub in subs:
            sub.undeclare()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        session.close()
    assert proc.returncode == 0, out.decode()[-2000:]
    for name in ("up", "down"):
        items = got[name]
        delays = np.array([t - sent[p] for t, p in items])
        print(f"{name}: {len(items)} of 200, one-way delay {np.median(delays) * 1e3:.0f} ms "
              f"median, {delays.min() * 1e3:.0f}-{delays.max() * 1e3:.0f} ms")
        assert all(p in sent for _, p in items)                 # the bytes, untouched
        assert 150 <= len(items) <= 199                         # 10 % lost
        assert delays.min() >= 0.15 - 0.005 and np.median(delays) < 0.3
        values = [pb.VelocityCommand.FromString(p).v_s_mps.x if name == "up"
                  else pb.AssistiveForce.FromString(p).f_a_n.x for _, p in items]
        assert values == sorted(values)                         # FIFO
    assert got["other"] == []


def test_the_sim_stack_runs_behind_a_delayed_link_with_the_tank(tmp_path):
    lines: list[str] = []
    sup = Supervisor(load_stack(ROOT / "deploy" / "sim-delay.toml"), out_dir=tmp_path,
                     echo=lines.append)
    runner = threading.Thread(target=lambda: sup.run(60.0), daemon=True)
    runner.start()
    log: dict[str, list] = {"state": [], "command": [], "force_ground": []}
    lock = threading.Lock()
    session = None
    try:
        assert _wait(lambda: bool(sup.endpoints), 10.0)
        session = zenoh.open(sup.session_config("test"))
        subs = []
        for name, key, mtype in (("state", "activeteleop/v1/uav1/master/state", pb.MasterState),
                                 ("command", "activeteleop/v1/uav1/master/command",
                                  pb.VelocityCommand),
                                 ("force_ground", "activeteleop/v1/uav1-ground/estimator/force",
                                  pb.AssistiveForce)):
            dec = codec.Decoder(mtype)

            def on_sample(sample, name=name, key=key, dec=dec):
                msg = dec(sample.payload, key=key)
                if msg is not None:
                    with lock:
                        log[name].append((time.time_ns(), msg))

            subs.append(session.declare_subscriber(key, on_sample))
        assert _wait(lambda: len(log["state"]) > 0, 40.0), "\n".join(lines[-30:])
        time.sleep(15.0)
    finally:
        if session is not None:
            session.close()
        sup.request_stop("test done")
        runner.join(timeout=30)
    with lock:
        states = [m for _, m in log["state"]]
        cmd_age = np.array([(t - m.header.stamp_ns) * 1e-9 for t, m in log["command"]])
        force_age = np.array([(t - m.header.stamp_ns) * 1e-9 for t, m in log["force_ground"]])
    last = states[-1]
    print(f"command age at the vehicle {np.median(cmd_age) * 1e3:.0f} ms, force age at the "
          f"ground {np.median(force_age) * 1e3:.0f} ms; tank {last.tank_level:.2e}, coupling "
          f"{last.coupling_energy:.2e} of {last.tank_available:.2e} available; "
          f"{sum(m.force_fresh for m in states)}/{len(states)} states with a fresh force")
    assert all(m.tank_enabled for m in states)
    assert min(m.tank_level for m in states) >= 1e-4 - 1e-12          # the floor
    assert all(m.coupling_energy <= m.tank_available for m in states)
    assert np.median(cmd_age) >= 0.1 and np.median(force_age) >= 0.1  # half the round trip
    assert sum(m.force_fresh for m in states) > len(states) // 2      # the force gets through
    with lock:
        speeds = [np.linalg.norm(messages.vector(m.v_s_mps)) for _, m in log["command"]]
    assert max(speeds) > 0.05                                         # the master flies it
