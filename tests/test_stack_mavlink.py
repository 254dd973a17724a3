"""The whole stack with the MAVLink bridge and the vehicle emulator in place of uav-sim.

deploy/px4-emulator.toml as real processes (emulator, recorder, mavlink-bridge, camera
rendering at the emulated vehicle's position, vision, estimator, master), on a free UDP port:
the test, as the operator, arms, takes off to 32 m and engages; the simulated operator at the
master then flies it, and the estimates converge as with uav-sim.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import zenoh_config
from activeteleop.services.uav_sim.service import UavSimSettings, features
from activeteleop.tools.bus import vehicle as vehicle_cli
from activeteleop.tools.launcher.stack import load_stack
from activeteleop.tools.launcher.supervisor import Supervisor

ROOT = Path(__file__).resolve().parents[1]
V = "uav1"
FLY_S = 24.0


def _stack(tmp: Path) -> Path:
    port = zenoh_config.free_port()
    bridge = tmp / "bridge.toml"
    bridge.write_text(f'[mavlink-bridge]\nurl = "udpin:127.0.0.1:{port}"\n'
                      "flight_height_m = 32.0\n")
    text = (ROOT / "deploy" / "px4-emulator.toml").read_text()
    assert "udpout:127.0.0.1:14540" in text and "{stack_dir}/config/bridge-px4-sitl.toml" in text
    text = text.replace("udpout:127.0.0.1:14540", f"udpout:127.0.0.1:{port}")
    text = text.replace("{stack_dir}/config/bridge-px4-sitl.toml", str(bridge))
    text = text.replace("{stack_dir}/config/", str(ROOT / "deploy" / "config") + "/")
    path = tmp / "stack.toml"
    path.write_text(text)
    return path


def test_the_stack_flies_the_emulated_px4_and_the_estimates_converge(tmp_path):
    lines: list[str] = []
    sup = Supervisor(load_stack(_stack(tmp_path)), out_dir=tmp_path / "out", echo=lines.append)
    codes: list[int] = []
    runner = threading.Thread(target=lambda: codes.append(sup.run(180.0)), daemon=True)
    runner.start()
    session = None
    log: dict[str, list] = {"vehicle": [], "map": [], "state": [], "force": []}
    lock = threading.Lock()
    try:
        deadline = time.monotonic() + 10
        while not sup.endpoints and time.monotonic() < deadline:
            time.sleep(0.01)
        session = zenoh.open(sup.session_config("test"))
        subs = []
        for name, (service, topic, mtype) in {
                "vehicle": ("mavlink-bridge", "vehicle", pb.VehicleStatus),
                "map": ("estimator", "map", pb.FeatureMap),
                "state": ("uav-sim", "state", pb.UavState),
                "force": ("estimator", "force", pb.AssistiveForce)}.items():
            key, dec = keys.key(V, service, topic), codec.Decoder(mtype)

            def on_sample(sample, name=name, key=key, dec=dec):
                msg = dec(sample.payload, key=key)
                if msg is not None:
                    with lock:
                        log[name].append((time.monotonic(), msg))

            subs.append(session.declare_subscriber(key, on_sample))

        def wait(name, predicate, timeout_s):
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                with lock:
                    if log[name] and predicate(log[name][-1][1]):
                        return log[name][-1][1]
                time.sleep(0.05)
            raise AssertionError(f"{name}: not within {timeout_s} s; last "
                                 f"{log[name][-1][1] if log[name] else None}\n"
                                 + "\n".join(lines[-40:]))

        def operator(action, altitude=0.0):
            vehicle_cli.send(session, V, action, altitude, wait_s=0.3, out=lambda _: None)

        wait("vehicle", lambda s: s.connected and s.autopilot == "px4", 40.0)
        operator("arm")
        wait("vehicle", lambda s: s.armed, 10.0)
        operator("takeoff", 32.0)
        wait("state", lambda m: m.position_m.z > 31.0, 30.0)
        t_up = time.monotonic()
        operator("engage")
        wait("vehicle", lambda s: s.mode == "OFFBOARD", 10.0)
        t_engaged = time.monotonic()
        time.sleep(FLY_S)
        with lock:
            states = [m for t, m in log["state"] if t > t_engaged]
            maps = [m for t, m in log["map"] if t > t_up]
            forces = [m for t, m in log["force"] if t > t_engaged]
    finally:
        if session is not None:
            session.close()
        sup.request_stop("test done")
        runner.join(timeout=30)
    assert not runner.is_alive()

    # the vehicle flew under the master's commands, at the flight height
    path = np.array([messages.vector(m.position_m) for m in states])
    assert np.linalg.norm(path[-1, :2] - path[0, :2]) > 3.0
    assert np.all(np.abs(path[:, 2] - 32.0) < 1.5)
    assert all(m.header.source == "mavlink-bridge" for m in states)
    assert any(m.mode == pb.FLIGHT_MODE_VELOCITY for m in states)
    assert len(forces) > 10 * FLY_S          # a force per image (15 Hz camera)

    # the estimates converge from the first map at the flight height: chi_tot over the tracked
    # features, truth = the rendered world
    truth = features(UavSimSettings())
    with lock:
        states_all = [m for _, m in log["state"]]
    stamps = np.array([m.header.stamp_ns for m in states_all])

    def chi_tot(fmap):
        k = int(np.argmin(np.abs(stamps - fmap.header.stamp_ns)))
        p = messages.vector(states_all[k].position_m)
        a = messages.feature_map_arrays(fmap)
        ids = a.ids[a.tracked]
        chi = 1.0 / np.linalg.norm(truth[ids] - p, axis=1)
        err = np.abs(a.inverse_depth[a.tracked] - chi)
        return float(err.sum()), ids.size, float(np.mean(err / chi))

    first, n_first, rel_first = chi_tot(maps[0])
    last, n_last, rel_last = chi_tot(maps[-1])
    print(f"chi_tot {first:.4f} 1/m over {n_first} -> {last:.4f} over {n_last} "
          f"({len(maps)} maps), mean relative error {rel_first:.1%} -> {rel_last:.1%}; "
          f"flew {np.linalg.norm(path[-1, :2] - path[0, :2]):.1f} m")
    assert n_last >= 3 and last < first and rel_last < 0.05
