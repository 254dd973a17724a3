"""The ground station and the vehicle on two hosts (issue 13): `activeteleop demo netns
--vehicle px4` makes two network namespaces joined by a veth pair, runs deploy/ground.toml and
deploy/vehicle-px4.toml in them (each host its router, the routers over mutual TLS with the
access control of protocol/access.py; the PX4 emulator behind the MAVLink bridge), sends rogues
at every listener while the vehicle is disarmed, arms, takes off and engages from the ground,
cuts the link for 3 s, and removes everything at exit. One run of the real processes; the
assertions read its summary.json."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from activeteleop.tools.hosts.netns import leftover_namespaces

FLOW_S = 11.0
CUT_AT_S = 5.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("netns")
    done = subprocess.run(
        [sys.executable, "-m", "activeteleop", "demo", "netns", "--duration", f"{FLOW_S:g}",
         "--out", str(out), "--vehicle", "px4", "--rogue-seconds", "2",
         "--cut-at", f"{CUT_AT_S:g}",
         "--cut-for", "2.5", "--latency-rounds", "1"], capture_output=True, text=True,
        timeout=240)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out, json.loads((out / "summary.json").read_text()), done.stdout


def test_the_authorised_path_flows_at_its_normal_rates(demo):
    _, s, _ = demo
    assert s["commands_at_vehicle_hz"] > 100          # the master's 200 Hz commands
    assert s["forces_at_ground_hz"] > 5               # the estimator's per-frame forces
    assert s["image_to_force_at_ground_ms"]["p50"] < 250   # 2 cores for both hosts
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
    assert rogues["attempts"] == 12
    assert {r["from"] for r in rogues["by_attempt"]} == {"ground", "vehicle", "ground-router"}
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
    # the autopilot stayed disarmed while they tried (the bridge's own report)
    autopilot = s["autopilot"]
    assert autopilot["statuses_while_rogues_tried"] > 3
    assert autopilot["armed_while_rogues_tried"] is False


def test_a_cut_link_gives_hover_and_a_zero_force_then_recovers_without_re_engaging(demo):
    _, s, _ = demo
    cut = s["link_cut"]
    assert cut["uav_speed_before_mps"] > 0.1         # it was flying
    # hover is commanded within 1 s (the bridge's zero setpoints after its 0.5 s time-out);
    # the emulated vehicle then brakes to a standstill
    assert cut["hover_commanded_after_s"] is not None and cut["hover_commanded_after_s"] < 1.0
    assert cut["hover_after_s"] is not None and cut["hover_after_s"] < 3.0
    assert cut["ground_force_zero_after_s"] is not None
    assert cut["ground_force_zero_after_s"] < 0.5
    # the link comes back: commands flow again, and the vehicle stays in hold
    assert cut["commands_again_after_s"] is not None and cut["commands_again_after_s"] < 5.0
    autopilot = s["autopilot"]
    assert autopilot["mode_before_cut"] == "OFFBOARD"
    assert autopilot["mode_after_link_back"] not in (None, "OFFBOARD")
    assert cut["uav_moved_again_after_s"] is None
    # the status carries the newest event at 2 Hz: the HOLD's own line may be overtaken by
    # the mode change it causes within the same half second
    assert any("link to the ground lost" in e or "not re-engaged" in e
               for e in autopilot["events"])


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
