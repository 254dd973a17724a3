"""The ground station and the vehicle on two hosts (issue 13): `activeteleop demo netns` makes
two network namespaces joined by a veth pair, runs deploy/ground.toml and deploy/vehicle.toml
in them (each host its router, the routers over mutual TLS with the access control of
protocol/access.py), sends rogues at both hosts' listeners, cuts the link for 3 s, and removes
everything at exit. One run of the real processes; the assertions read its summary.json and
the probes' logs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from activeteleop.tools.netns import leftover_namespaces

FLOW_S = 16.0
CUT_AT_S = 9.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("netns")
    done = subprocess.run(
        [sys.executable, "-m", "activeteleop", "demo", "netns", "--duration", f"{FLOW_S:g}",
         "--out", str(out), "--rogue-seconds", "3", "--cut-at", f"{CUT_AT_S:g}",
         "--cut-for", "3", "--latency-rounds", "1"], capture_output=True, text=True,
        timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), done.stdout


def test_the_authorised_path_flows_at_its_normal_rates(demo):
    _, s, _ = demo
    assert s["commands_at_vehicle_hz"] > 100          # the master's 200 Hz commands
    assert s["forces_at_ground_hz"] > 5               # the estimator's per-frame forces
    assert s["image_to_force_at_ground_ms"]["p50"] < 100
    assert s["command_age_at_vehicle_ms"]["p50"] < 20


def test_raw_images_do_not_cross_the_link_and_previews_do(demo):
    _, s, _ = demo
    assert s["raw_images_at_ground"] == 0
    assert s["previews_at_ground_hz"] > 2               # the vehicle's 5 Hz JPEG


def test_the_clocks_are_compared_and_tls_is_timed_beside_tcp(demo):
    _, s, _ = demo
    clock = s["clock_offset_vehicle_minus_ground"]
    assert clock["answers"] > 5 and abs(clock["offset_ms"]) < 5     # one machine, one clock
    for size in ("64_bytes", "30000_bytes"):
        assert s["link_round_trip_ms"][size]["tcp"]["n"] > 150
        assert s["link_round_trip_ms"][size]["tls"]["n"] > 150


def test_rogues_neither_fly_nor_arm_nor_read_the_vehicle(demo):
    out, s, _ = demo
    rogues = s["rogues"]
    kinds = {(r["kind"], r["from"]) for r in rogues["by_attempt"]}
    assert kinds >= {(k, h) for k in ("plain", "no-certificate", "other-ca", "vision")
                     for h in ("ground", "vehicle")}
    assert rogues["attempts"] == 8
    assert rogues["commands_delivered"] == 0         # no command, no arm at the vehicle
    assert rogues["samples_read"] == 0               # no image, no command, no state read
    # a client without a certificate of this CA is refused at the handshake, on both hosts
    for r in rogues["by_attempt"]:
        if r["kind"] in ("plain", "no-certificate", "other-ca"):
            assert not r["session"], r
    # a valid certificate of a role the table does not know joins, and gets nothing through
    vision = [r for r in rogues["by_attempt"] if r["kind"] == "vision"]
    assert all(r["sent"] > 0 and r["delivered"] == 0 for r in vision)
    # a stolen ground key on the vehicle's host may command as the ground does, and still
    # never reads the raw images
    stolen = rogues["stolen_ground_key"]
    assert stolen["session"] and stolen["read"]["uav-sim/camera/image"] == 0


def test_a_cut_link_gives_hover_and_a_zero_force_then_recovers(demo):
    _, s, _ = demo
    cut = s["link_cut"]
    assert cut["uav_speed_before_mps"] > 0.1         # it was flying
    assert cut["hover_after_s"] is not None and cut["hover_after_s"] < 1.0
    assert cut["ground_force_zero_after_s"] is not None
    assert cut["ground_force_zero_after_s"] < 0.5
    assert cut["commands_again_after_s"] is not None and cut["commands_again_after_s"] < 5.0


def test_the_hosts_are_removed_at_exit(demo):
    _, _, stdout = demo
    assert leftover_namespaces("at") == []
    assert "link restored" in stdout


def test_sigint_mid_run_removes_the_hosts(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "activeteleop", "demo", "netns", "--duration", "60",
         "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not leftover_namespaces("at"):
            time.sleep(0.2)
        assert leftover_namespaces("at"), "the demo made no namespaces"
        time.sleep(3.0)                                # the stacks are starting
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out[-2000:]
    assert "interrupted" in out
    assert leftover_namespaces("at") == []
