"""User errors in the `activeteleop` command: exit 2, one line on stderr, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "activeteleop", *args], capture_output=True,
                          text=True, timeout=60, cwd=cwd)


@pytest.mark.parametrize(("args", "line"), [
    (("replay", "x.mcap", "--rate", "0"),
     "activeteleop replay: error: argument --rate: must be a number above 0, got 0 "
     "(see activeteleop replay --help)"),
    (("replay", "x.mcap", "--rate", "abc"),
     "activeteleop replay: error: argument --rate: not a number: 'abc' "
     "(see activeteleop replay --help)"),
    (("vehicle", "takeoff", "--altitude", "-5"),
     "activeteleop vehicle: error: argument --altitude: must be a number of at least 0, got -5 "
     "(see activeteleop vehicle --help)"),
    (("experiment", "fig3", "--seeds", "0"),
     "activeteleop experiment: error: argument --seeds: must be at least 1, got 0 "
     "(see activeteleop experiment --help)"),
    (("up", "nowhere/sim.toml"),
     "activeteleop up: no stack file 'nowhere/sim.toml'; the shipped stacks are "
     "ardupilot-sitl, fleet, ground, px4-emulator, px4-sitl, replay-estimator, sim, sim-console, "
     "sim-delay, sim-foxglove, vehicle, vehicle-px4 (activeteleop up NAME)"),
    (("run", "estimator", "--config", "/nonexistent.toml"),
     "activeteleop run: /nonexistent.toml: cannot read the settings file: "
     "No such file or directory"),
])
def test_a_user_error_is_one_line_and_exit_2(args, line):
    done = _cli(*args)
    assert (done.returncode, done.stderr) == (2, line + "\n")


def test_a_path_that_cannot_be_read_is_a_user_error(tmp_path):
    done = _cli("plot", str(tmp_path), "--out", str(tmp_path / "plots"))
    assert (done.returncode, done.stderr) == (
        2, f"activeteleop plot: {tmp_path} is a folder, not an MCAP file\n")


@pytest.mark.parametrize("content, what", [
    (b"hello, not a recording\n", "is not an MCAP file (no MCAP magic at its start)"),
    (b"\x89MCAP1\r\n", "is not an MCAP file (no MCAP magic at its start)")])
@pytest.mark.parametrize("command", [
    ("plot", "{file}", "--out", "{tmp}/plots"),
    ("replay", "{file}", "--offline", "--out", "{tmp}/x.mcap"),
    ("replay", "{file}", "--rate", "2")])
def test_a_file_that_is_not_mcap_is_refused_as_such(tmp_path, content, what, command):
    """Before: plot drew empty plots and replay --offline printed '-> x.mcap', both exit 0."""
    path = tmp_path / "notes.mcap"
    path.write_bytes(content)
    args = [a.format(file=path, tmp=tmp_path) for a in command]
    done = _cli(*args)
    assert (done.returncode, done.stderr) == (2, f"activeteleop {command[0]}: {path} {what}\n")
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "plots").exists()


def test_version_and_help_with_examples():
    done = _cli("--version")
    assert done.returncode == 0 and done.stdout.startswith("activeteleop 0.")
    done = _cli("--help")
    assert done.returncode == 0 and "examples:" in done.stdout
    assert "more subcommands land" not in done.stdout


def test_a_bad_stack_file_names_its_line_and_key(tmp_path):
    (tmp_path / "s.toml").write_text('[services.a]\ncommand = "x"\nrestart = 3\nfoo = 1\n')
    done = _cli("up", "s.toml", cwd=tmp_path)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        "activeteleop up: s.toml, line 3: services.a.restart: must be a string, got integer 3",
        "s.toml, line 4: services.a.foo: unknown field (known fields: command, args, env, "
        "vehicle, service, depends_on, ready, ready_timeout_s, restart, max_restarts, backoff, "
        "cwd, nice)"]
