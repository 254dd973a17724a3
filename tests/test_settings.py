"""Service settings files: typed by the settings class, everything unknown refused, and every
error one line naming the file, the table and the key."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass

import pytest

from activeteleop.services.runtime.settings import SettingsError, load_settings


@dataclass(frozen=True)
class S:
    rate_hz: float = 1.0
    count: int = 2
    on: bool = False
    name: str = "x"
    keys: tuple[str, ...] = ("a",)
    source: str | int = ""


def _load(tmp_path, text: str, defaults=None):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path, load_settings(path, "svc", defaults or S())


def test_values_are_converted_to_the_annotated_types(tmp_path):
    _, s = _load(tmp_path, 'rate_hz = 2\n[svc]\nrate_hz = 3\nkeys = ["p", "q"]\nsource = 0\n')
    assert s == S(rate_hz=3.0, keys=("p", "q"), source=0)
    assert isinstance(s.rate_hz, float)
    _, s = _load(tmp_path, 'count = 5\nname = "top"\n')
    assert (s.count, s.name) == (5, "top")
    _, s = _load(tmp_path, "[svc]\non = true\n", S(count=9))
    assert (s.on, s.count) == (True, 9)  # the given defaults, not the class's
    assert load_settings(None, "svc", S(count=4)) == S(count=4)


@pytest.mark.parametrize(("text", "message"), [
    ('[svc]\nrate_hz = "fast"', "svc.rate_hz: expected a number, got a string ('fast')"),
    ("[svc]\nrate_hz = nan", "svc.rate_hz: must be a finite number, got nan"),
    ("rate_hz = inf", "svc.rate_hz: must be a finite number, got inf"),
    ("[svc]\ncount = 2.5", "svc.count: expected an integer, got a number (2.5)"),
    ("[svc]\ncount = true", "svc.count: expected an integer, got true or false (True)"),
    ("[svc]\non = 1", "svc.on: expected true or false, got an integer (1)"),
    ("[svc]\nname = 3", "svc.name: expected a string, got an integer (3)"),
    ('[svc]\nkeys = "p"', "svc.keys: expected an array, got a string ('p')"),
    ('[svc]\nkeys = ["p", 1]', "svc.keys[1]: expected a string, got an integer (['p', 1])"),
    ("[svc]\nsource = true", "svc.source: expected an integer or a string, got true or false"),
    ("[svc]\nrat_hz = 1", "svc: unknown key 'rat_hz' (the settings of svc: rate_hz, count, on, "
                          "name, keys, source)"),
    ("rat_hz = 1", "top level: unknown key 'rat_hz' (the settings of svc"),
    ("[svx]\nrate_hz = 1", "unknown table [svx]: this file configures svc, whose settings go "
                           "in [svc] (or at the top level)"),
    ("[svc]\nrate_hz = 1\n[svc.more]\nx = 1", "svc: unknown key 'more'"),
    ("svc = 3", "svc must be a table, got integer 3"),
    ("[svc\nrate_hz = 1", "not valid TOML: "),
])
def test_a_bad_file_names_the_file_table_and_key_on_one_line(tmp_path, text, message):
    path = tmp_path / "s.toml"
    path.write_text(text + "\n")
    with pytest.raises(SettingsError) as err:
        load_settings(path, "svc", S())
    assert str(err.value).startswith(f"{path}: {message}"), str(err.value)
    assert "\n" not in str(err.value)


def test_a_missing_file_is_a_settings_error(tmp_path):
    with pytest.raises(SettingsError, match=f"^{tmp_path}/none.toml: cannot read the settings "
                       "file: No such file or directory$"):
        load_settings(tmp_path / "none.toml", "svc", S())


@pytest.mark.parametrize(("text", "message"), [
    ("[master]\nrate_hz = \"fast\"\n", "master.rate_hz: expected a number, got a string"),
    ("[master]\nrat_hz = 1\n", "master: unknown key 'rat_hz'"),
    ("[mastr]\nrate_hz = 1\n", "unknown table [mastr]"),
    ("[master]\noperator = \"joystick\"\n", "master.operator must be one of wander, sim, "
     "released, console, evdev, foxglove, external, got 'joystick'"),
    ("[master]\ntank = true\ntank_floor = 1.0\n", "the tank needs 0 <= floor <= initial"),
])
def test_a_service_given_a_bad_file_exits_2_with_one_line(tmp_path, text, message):
    path = tmp_path / "master.toml"
    path.write_text(text)
    done = subprocess.run([sys.executable, "-m", "activeteleop", "run", "master", "--config",
                           str(path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == f"activeteleop run: {path}: {message}" or \
        done.stderr.strip().startswith(f"activeteleop run: {path}: {message}"), done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(("service", "text", "message"), [
    ("operator-console", "[operator-console]\nport = 70000\n",
     "operator-console.port must be in 0..65535 (0: any free port), got 70000"),
    ("input", "[input]\nmapping = \"wheel\"\n",
     "input.mapping must be one of gamepad, joystick, spacemouse, got 'wheel'"),
])
def test_the_pilots_services_name_a_bad_value_and_its_file(tmp_path, service, text, message):
    path = tmp_path / "s.toml"
    path.write_text(text)
    done = subprocess.run([sys.executable, "-m", "activeteleop", "run", service, "--config",
                           str(path)], capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stderr.strip()) == (2, f"activeteleop run: {path}: {message}")
