"""The wheel, as a user installs it: built from a copy of the repository, installed into a fresh
virtual environment outside the checkout, it runs the shipped stacks from any folder.

The fresh environment gets only the wheel; its dependencies come from the test's own
environment through a ``.pth`` line (installing numpy, zenoh, pybullet... again would need the
package index and minutes). That line adds the folder to the path without running the ``.pth``
files in it, so the editable install of the checkout is not seen: the test checks that every
module and stack file comes from the fresh environment.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]
_NOT_SOURCE = shutil.ignore_patterns(".git", ".venv", "build", "out", "mutants", "__pycache__",
                                     ".hypothesis", ".pytest_cache", ".ruff_cache", "*.egg-info")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from a copy of the repository (the build writes into its source tree)."""
    base = tmp_path_factory.mktemp("wheel")
    source = base / "source"
    shutil.copytree(ROOT, source, ignore=_NOT_SOURCE)
    done = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet",
         "--wheel-dir", str(base / "dist"), str(source)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    (path,) = (base / "dist").glob("activeteleop-*.whl")
    return path


@pytest.fixture(scope="module")
def fresh(wheel, tmp_path_factory) -> dict:
    """A fresh virtual environment with the wheel installed; returns its paths and environment."""
    base = tmp_path_factory.mktemp("fresh")
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    python = venv / "bin" / "python"
    site = Path(subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True).stdout.strip())
    (site / "dependencies-of-the-test.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    done = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
         "--no-index", "--quiet", str(wheel)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "ACTIVETELEOP_ZENOH_CONNECT")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    work = base / "work"
    work.mkdir()
    return {"venv": venv, "site": site, "env": env, "work": work,
            "cli": str(venv / "bin" / "activeteleop"), "python": str(python)}


def _run(fresh: dict, *args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([fresh["cli"], *args], cwd=fresh["work"], env=fresh["env"],
                          capture_output=True, text=True, timeout=timeout)


def test_the_wheel_ships_the_stacks_configs_layout_and_schema(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("activeteleop/cli.py", "activeteleop/services/estimator/ekf.py",
                 "activeteleop/tools/launcher/supervisor.py", "activeteleop/protocol/codec.py",
                 "activeteleop/deploy/sim.toml", "activeteleop/deploy/px4-emulator.toml",
                 "activeteleop/deploy/replay-estimator.toml",
                 "activeteleop/deploy/config/estimator-replay.toml",
                 "activeteleop/deploy/foxglove/activeteleop-layout.json",
                 "activeteleop/protocol/proto/activeteleop/v1/messages.proto"):
        assert name in names, name
    tops = {name.split("/", 1)[0] for name in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"activeteleop"}


def test_the_installed_package_is_the_wheels_not_the_checkouts(fresh):
    done = subprocess.run(
        [fresh["python"], "-c",
         "import activeteleop, activeteleop.services.master.tank as t, activeteleop.deploy as d; "
         "print(activeteleop.__file__); print(t.__file__); print(d.stack_path('sim'))"],
        cwd=fresh["work"], env=fresh["env"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    for line in done.stdout.split():
        assert Path(line).is_relative_to(fresh["site"]), line


def test_a_shipped_stack_runs_by_name_from_any_folder_and_replays_into_a_fresh_estimator(fresh):
    out = fresh["work"] / "flight"
    done = _run(fresh, "up", "sim", "--duration", "10", "--out", str(out), timeout=120)
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-2000:])
    recording = out / "recording.mcap"
    with recording.open("rb") as fh:
        topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    assert "activeteleop/v1/uav1/estimator/force" in topics

    replayed = fresh["work"] / "replayed"
    done = _run(fresh, "replay", str(recording), "--rate", "4", "--into", "estimator", "--out",
                str(replayed), "--quiet", timeout=180)
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-2000:])
    with (replayed / "recording.mcap").open("rb") as fh:
        counts = make_reader(fh).get_summary().statistics.channel_message_counts
        channels = make_reader(fh).get_summary().channels
    by_topic = {channels[c].topic: n for c, n in counts.items()}
    assert by_topic.get("activeteleop/v1/uav1/estimator/map", 0) > 0


def test_the_px4_emulator_stack_runs_from_the_wheel(fresh):
    out = fresh["work"] / "emulator"
    done = _run(fresh, "up", "px4-emulator", "--duration", "6", "--out", str(out), timeout=120)
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-2000:])
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    ready = {e["service"] for e in events if e["kind"] == "ready"}
    assert {"emulator", "mavlink-bridge", "camera", "vision", "estimator", "master"} <= ready


def test_a_missing_stack_names_the_shipped_ones(fresh):
    done = _run(fresh, "up", "deploy/sim.toml", "--duration", "1", timeout=60)
    assert done.returncode == 2
    assert "no stack file 'deploy/sim.toml'; the shipped stacks are" in done.stderr
    assert "px4-emulator" in done.stderr and "\n" not in done.stderr.strip()
