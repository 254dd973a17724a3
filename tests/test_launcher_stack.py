"""Stack files: parsing, defaults, and bad files refused with the field and the line."""

from __future__ import annotations

import re
import sys
import textwrap
from pathlib import Path

import pytest

from activeteleop.tools.launcher import stack as st
from activeteleop.tools.launcher.stack import StackError, load_stack, parse_stack


def refuse(text: str) -> str:
    """The message of the StackError that parsing `text` raises."""
    with pytest.raises(StackError) as info:
        parse_stack(textwrap.dedent(text).lstrip("\n"), "bad.toml")
    return str(info.value)


def test_docstring_example_is_a_valid_stack(tmp_path):
    block = st.__doc__.split(".. code-block:: toml", 1)[1].split("\nPlaceholders", 1)[0]
    text = textwrap.dedent(block)
    stack = parse_stack(text, tmp_path / "sim.toml")
    assert stack.name == "sim" and stack.vehicle == "uav1" and stack.duration_s == 60.0
    assert stack.order == ("uav-sim", "uav-sim-2", "estimator")
    est = stack.services["estimator"]
    assert est.restart == "on-failure" and est.depends_on == ("uav-sim",)
    assert est.backoff == st.Backoff(0.5, 2.0, 10.0, 30.0)
    second = stack.services["uav-sim-2"]
    assert (second.vehicle, second.service) == ("uav2", "uav-sim")
    assert (est.vehicle, est.service) == ("uav1", "estimator")
    assert stack.vehicles == ("uav1", "uav2")


def test_a_full_stack_parses_with_defaults_and_placeholders(tmp_path):
    path = tmp_path / "demo.toml"
    path.write_text(textwrap.dedent("""
        vehicle = "uav7"
        ready_timeout_s = 4
        [env]
        COMMON = 3
        [zenoh]
        listen = ["tcp/127.0.0.1:0"]
        [services.late]
        command = ["{python}", "late.py"]
        depends_on = ["early"]
        restart = "on-failure"
        max_restarts = 2
        backoff = { initial_s = 0.1, factor = 3, max_s = 0.5 }
        [services.early]
        command = "{python} -c 'print(1)' --flag"
        args = ["{stack_dir}/x", "{vehicle}-{service}"]
        env = { A = "b", N = 1.5 }
        ready = "started"
        ready_timeout_s = 2.5
        cwd = "sub"
    """))
    stack = load_stack(path)
    assert stack.name == "demo"  # the file's stem
    assert stack.order == ("early", "late")  # dependencies first, file order otherwise
    assert stack.env == {"COMMON": "3"}
    early, late = stack.services["early"], stack.services["late"]
    assert early.command == ("{python}", "-c", "print(1)", "--flag", "{stack_dir}/x",
                             "{vehicle}-{service}")
    assert early.env == {"A": "b", "N": "1.5"}
    assert early.ready == "started" and early.ready_timeout_s == 2.5 and early.cwd == "sub"
    assert early.restart == "never" and early.line == 14
    assert late.ready_timeout_s == 4.0 and late.max_restarts == 2 and late.line == 8
    assert [late.backoff.delay(n) for n in (1, 2, 3)] == pytest.approx([0.1, 0.3, 0.5])
    expanded = [stack.expand(early, part, None) for part in early.command]
    assert expanded[0] == sys.executable
    assert expanded[4:] == [f"{tmp_path}/x", "uav7-early"]
    assert not stack.uses_out()


def test_out_placeholder_needs_an_output_folder():
    stack = parse_stack('[services.a]\ncommand = ["rec", "--dir", "{out}/rec"]\n', "s.toml")
    assert stack.uses_out()
    spec = stack.services["a"]
    assert stack.expand(spec, "{out}/rec", Path("/tmp/o")) == "/tmp/o/rec"
    with pytest.raises(StackError, match="--out"):
        stack.expand(spec, "{out}/rec", None)


# ---- the bad files of the issue: unknown field, missing command, cycle, restart, dependency ----
def test_unknown_field_names_field_and_line():
    msg = refuse("""
        name = "t"
        [services.a]
        command = ["x"]
        restrat = "on-failure"
    """)
    assert msg.startswith("bad.toml, line 4: services.a.restrat: unknown field")
    assert "restart" in msg  # the known fields are listed


def test_unknown_top_level_field():
    msg = refuse("""
        vehicel = "uav1"
        [services.a]
        command = "x"
    """)
    assert "line 1: vehicel: unknown field" in msg


def test_missing_command_names_the_service_table_line():
    msg = refuse("""
        [services.a]
        command = "x"

        [services.b]
        depends_on = ["a"]
    """)
    assert msg.startswith("bad.toml, line 4: services.b.command: missing")


def test_dependency_cycle_is_named_with_its_line():
    msg = refuse("""
        [services.a]
        command = "x"
        depends_on = ["b"]
        [services.b]
        command = "x"
        depends_on = ["c"]
        [services.c]
        command = "x"
        depends_on = ["a"]
    """)
    assert msg == "bad.toml, line 3: services.a.depends_on: dependency cycle: a -> b -> c -> a"


def test_self_dependency():
    msg = refuse('[services.a]\ncommand = "x"\ndepends_on = ["a"]\n')
    assert msg == "bad.toml, line 3: services.a.depends_on: a service cannot depend on itself"


def test_bad_restart_policy():
    msg = refuse("""
        [services.a]
        command = "x"
        restart = "always"
    """)
    assert msg == ('bad.toml, line 3: services.a.restart: must be "never" or "on-failure", '
                   'got "always"')


def test_unknown_dependency():
    msg = refuse("""
        [services.a]
        command = "x"
        depends_on = ["ghost"]
    """)
    assert msg.startswith('bad.toml, line 3: services.a.depends_on: unknown service "ghost"')


@pytest.mark.parametrize(("line", "field", "expect"), [
    ('command = 5', "services.a.command", "must be an array of strings, got integer 5"),
    ('command = ["x", 3]', "services.a.command", "item 1 is integer 3"),
    ('command = []', "services.a.command", "must not be empty"),
    ('command = "x \'unclosed"', "services.a.command", "cannot be split"),
    ('command = "x"\nmax_restarts = "3"', "services.a.max_restarts",
     'must be an integer, got string "3"'),
    ('command = "x"\nmax_restarts = -1', "services.a.max_restarts", "at least 0"),
    ('command = "x"\ndepends_on = "b"', "services.a.depends_on", "must be an array of strings"),
    ('command = "x"\nbackoff = 2', "services.a.backoff", "must be a table"),
    ('command = "x"\nready_timeout_s = 0', "services.a.ready_timeout_s", "greater than 0"),
    ('command = "x"\nready = "soon"', "services.a.ready", 'must be "liveliness" or "started"'),
    ('command = "x"\nenv = { X = [1] }', "services.a.env.X", "string or a number"),
    ('command = "x"\nargs = ["{pyton}"]', "services.a.args", "unknown placeholder {pyton}"),
    ('command = "x"\ncwd = true', "services.a.cwd", "must be a string, got boolean true"),
    ('command = "x"\nnice = 20', "services.a.nice", "must be at most 19, got 20"),
    ('command = "x"\nnice = -5', "services.a.nice", "at least 0"),
])
def test_wrong_types_name_field_and_line(line, field, expect):
    text = "name = \"t\"\n\n[services.a]\n" + line + "\n"
    msg = refuse(text)
    lineno = 3 + line.count("\n") + 1
    assert msg.startswith(f"bad.toml, line {lineno}: {field}: "), msg
    assert expect in msg


@pytest.mark.parametrize(("line", "message"), [
    ('command = 2.5', "services.a.command: must be an array of strings, got float 2.5"),
    ('command = [["x"]]', "services.a.command: must be an array of strings, item 0 is array "
                          "['x']"),
    ('command = { x = 1 }', "services.a.command: must be an array of strings, got table "
                            "{'x': 1}"),
    ('command = false', "services.a.command: must be an array of strings, got boolean false"),
    ('command = []', "services.a.command: must not be empty"),
    ('command = 1979-05-27', "services.a.command: must be an array of strings, got date "
                             "datetime.date(1979, 5, 27)"),
    ('command = "x"\nmax_restarts = 1.5', "services.a.max_restarts: must be an integer, got "
                                          "float 1.5"),
    ('command = "x"\nready_timeout_s = "1"', 'services.a.ready_timeout_s: must be a number, '
                                             'got string "1"'),
    ('command = "x"\nready_timeout_s = inf', "services.a.ready_timeout_s: must be a finite "
                                             "number greater than 0, got inf"),
    ('command = "x"\nbackoff = { factor = 0.5 }', "services.a.backoff.factor: must be a finite "
                                                  "number at least 1, got 0.5"),
    ('command = "x"\nenv = { X = true }', "services.a.env.X: an environment value must be a "
                                          "string or a number, got boolean true"),
])
def test_type_errors_give_the_whole_message(line, message):
    text = "[services.a]\n" + line + "\n"
    lineno = 1 + line.count("\n") + 1
    assert refuse(text) == f"bad.toml, line {lineno}: {message}"


def test_a_problem_without_a_line_names_the_file_and_sorts_first():
    checker = st._Checker(Path("f.toml"), st.LineIndex("a = 1\n[b]\nc = 2\n"))
    checker.error(("b", "c"), "second")
    checker.error(("a",), "on line 1")
    checker.error(("nowhere",), "first")
    assert checker.problems == ["f.toml: nowhere: first", "f.toml, line 1: a: on line 1",
                                "f.toml, line 3: b.c: second"]


def test_nested_tables_inline_tables_and_dotted_keys_are_located():
    msg = refuse("""
        [services]
        a = { command = "x", restrat = "never" }
        b.command = "x"
        b.restart = "sometimes"

        [services.c]
        command = "x"
        backoff = { initial_s = 1, facter = 2 }

        [services.d]
        command = "x"
        [services.d.backoff]
        initial_s = 1
        maxs = 3
    """)
    lines = msg.splitlines()
    assert lines[0].startswith("bad.toml, line 2: services.a.restrat: unknown field")
    assert lines[1].startswith('bad.toml, line 4: services.b.restart: must be "never"')
    assert lines[2].startswith("bad.toml, line 8: services.c.backoff.facter: unknown field")
    assert lines[3].startswith("bad.toml, line 14: services.d.backoff.maxs: unknown field")
    assert len(lines) == 4


def test_comments_and_multiline_strings_do_not_confuse_the_lines():
    msg = refuse('''
        # restrat = "x" in a comment
        [services.a]
        command = "x"
        env = { NOTE = """first
        restrat = 1
        """ }
        [services.b]
        command = "x" # restrat = 2
        "restrat" = "never"
    ''')
    assert msg.startswith('bad.toml, line 9: services.b.restrat: unknown field')


@pytest.mark.parametrize("name", ["Cam 1", "../../etc/x", "cam_1", "a.b", "", "é"])
def test_service_names_are_checked_whatever_their_readiness(name):
    for ready in ("liveliness", "started"):
        msg = refuse(f"""
            [services."{name}"]
            command = "x"
            ready = "{ready}"
        """)
        shown = name if name == "cam_1" else f'"{name}"'
        assert msg.startswith(f'bad.toml, line 1: services.{shown}: the service name '
                              f"{name!r} must match [a-z0-9-]+ (it names the service's log "
                              "file and its Zenoh keys)"), msg
    ok = parse_stack('[services.cam-1]\ncommand = "x"\n[services.2nd]\ncommand = "y"\n',
                     "ok.toml")
    assert list(ok.services) == ["cam-1", "2nd"]


def test_several_problems_are_reported_together_in_line_order():
    msg = refuse("""
        [services.b]
        depends_on = ["a"]
        restart = "often"
        [services.a]
        command = "x"
        wat = 1
    """)
    lines = msg.splitlines()
    assert [re.match(r"bad\.toml, line (\d+):", ln).group(1) for ln in lines] == ["1", "3", "6"]


def test_other_bad_files():
    assert "services: missing" in refuse('name = "t"\n')
    assert "no services" in refuse("[services]\n")
    assert "not valid TOML" in refuse('[services.a]\ncommand = "x\n')
    assert refuse('[services.a]\ncommand = "x\n').startswith("bad.toml, line 2: not valid TOML")
    assert "zenoh.listen" in refuse('[zenoh]\nlisten = ["nowhere"]\n[services.a]\ncommand="x"\n')
    assert "line 2: zenoh.config: no such file" in refuse(
        '[zenoh]\nconfig = "missing.json5"\n[services.a]\ncommand="x"\n')
    assert "line 1: vehicle:" in refuse('vehicle = "UAV/1"\n[services.a]\ncommand="x"\n')
    assert "line 2: shutdown.sigkill_s" in refuse(
        '[shutdown]\nsigkill_s = 0\n[services.a]\ncommand="x"\n')
    assert "max_s: must be at least initial_s" in refuse(
        '[services.a]\ncommand="x"\nbackoff = { initial_s = 2, max_s = 1 }\n')


def test_unreadable_file(tmp_path):
    with pytest.raises(StackError, match="cannot read the stack file"):
        load_stack(tmp_path / "nope.toml")


def test_backoff_delay_is_capped_without_overflow():
    from activeteleop.tools.launcher.stack import Backoff

    b = Backoff(initial_s=0.2, factor=10.0, max_s=5.0)
    assert b.delay(1) == 0.2
    assert b.delay(2) == pytest.approx(2.0)
    assert b.delay(3) == 5.0
    assert b.delay(10_000) == 5.0


@pytest.mark.parametrize("where", ['command = ["rec", "{out}/x"]', 'env = { D = "{out}" }',
                                   'cwd = "{out}"'])
def test_out_is_found_wherever_a_service_uses_it(where):
    text = "[services.a]\n" + ('command = "x"\n' if "command" not in where else "") + where + "\n"
    assert parse_stack(text, "s.toml").uses_out()
    top = '[env]\nD = "{out}"\n[services.a]\ncommand = "x"\n'
    assert parse_stack(top, "s.toml").uses_out()
    assert not parse_stack('[services.a]\ncommand = "x"\ncwd = "w"\n', "s.toml").uses_out()


def test_a_minimal_stack_takes_every_default():
    stack = parse_stack('[services.a]\ncommand = "x"\n', "/somewhere/mystack.toml")
    assert (stack.name, stack.vehicle, stack.duration_s) == ("mystack", "uav1", None)
    assert stack.shutdown == st.ShutdownSpec(sigint_s=5.0, sigterm_s=3.0, sigkill_s=2.0)
    assert stack.zenoh == st.ZenohSpec(listen=(), connect=(), service_listen=(), config=None)
    a = stack.services["a"]
    assert (a.ready, a.ready_timeout_s, a.restart, a.max_restarts, a.cwd) == (
        "liveliness", 15.0, "never", 5, None)
    assert a.backoff == st.Backoff(initial_s=0.5, factor=2.0, max_s=10.0, reset_after_s=30.0)
    assert a.env == {} and a.depends_on == ()


def test_zenoh_shutdown_and_backoff_tables_are_read_with_their_limits(tmp_path):
    config = tmp_path / "z.json5"
    config.write_text("{}")
    stack = parse_stack(textwrap.dedent("""
        [zenoh]
        listen = ["tcp/127.0.0.1:7447"]
        connect = ["tcp/10.0.0.2:7447"]
        service_listen = ["tcp/127.0.0.1:0", "udp/127.0.0.1:0"]
        config = "z.json5"
        [shutdown]
        sigint_s = 0
        sigterm_s = 0
        sigkill_s = 0.5
        [services.a]
        command = "x"
        backoff = { initial_s = 0, factor = 1, max_s = 0, reset_after_s = 0 }
        [services.b]
        command = "x"
        backoff = { initial_s = 2, max_s = 2 }
    """), tmp_path / "s.toml")
    assert stack.zenoh == st.ZenohSpec(listen=("tcp/127.0.0.1:7447",),
                                       connect=("tcp/10.0.0.2:7447",),
                                       service_listen=("tcp/127.0.0.1:0", "udp/127.0.0.1:0"),
                                       config=config)
    assert stack.shutdown == st.ShutdownSpec(0.0, 0.0, 0.5)
    assert stack.services["a"].backoff == st.Backoff(0.0, 1.0, 0.0, 0.0)
    assert stack.services["b"].backoff == st.Backoff(2.0, 2.0, 2.0, 30.0)   # max_s may = initial


@pytest.mark.parametrize(("text", "message"), [
    ('[zenoh]\nlisten = []\n', "bad.toml, line 2: zenoh.listen: the launcher needs at least "
                               "one endpoint to listen on"),
    ('[zenoh]\nconnect = ["nowhere"]\n', "bad.toml, line 2: zenoh.connect: "),
    ('[zenoh]\nservice_listen = ["nowhere"]\n', "bad.toml, line 2: zenoh.service_listen: "),
    ('[zenoh]\nconfig = 3\n', "bad.toml, line 2: zenoh.config: must be a string, got integer 3"),
    ('[zenoh]\nlisen = 1\n', "bad.toml, line 2: zenoh.lisen: unknown field (known fields: "
                             "listen, connect, service_listen, config, router, bus)"),
    ('[zenoh]\nbus = "udp"\n', "bad.toml, line 2: zenoh.bus: must be one of tls, unix, got "
                               "'udp'"),
    ('[shutdown]\nsigint = 1\n', "bad.toml, line 2: shutdown.sigint: unknown field (known "
                                 "fields: sigint_s, sigterm_s, sigkill_s)"),
    ('[shutdown]\nsigint_s = -1\n', "bad.toml, line 2: shutdown.sigint_s: must be a finite "
                                    "number at least 0, got -1"),
    ('[shutdown]\nsigterm_s = -1\n', "bad.toml, line 2: shutdown.sigterm_s: must be a finite "
                                     "number at least 0, got -1"),
    ('[shutdown]\nsigkill_s = 0\n', "bad.toml, line 2: shutdown.sigkill_s: must be a finite "
                                    "number greater than 0, got 0"),
    ('name = 5\n', "bad.toml, line 1: name: must be a string, got integer 5"),
    ('ready_timeout_s = 0\n', "bad.toml, line 1: ready_timeout_s: must be a finite number "
                              "greater than 0, got 0"),
])
def test_top_level_tables_name_their_field(text, message):
    msg = refuse(text + '[services.a]\ncommand = "x"\n')
    assert msg.startswith(message), msg
    assert len(msg.splitlines()) == 1


KNOWN = " (known: {python}, {stack_dir}, {out}, {vehicle}, {service})"


@pytest.mark.parametrize(("service", "message"), [
    ('command = "x"\ncwd = "{nope}"', "services.a.cwd: unknown placeholder {nope}" + KNOWN),
    ('command = ["{nope}"]', "services.a.command: unknown placeholder {nope}" + KNOWN),
    ('command = "x"\nbackoff = { initial_s = -1 }', "services.a.backoff.initial_s: must be a "
                                                    "finite number at least 0, got -1"),
    ('command = "x"\nbackoff = { max_s = -1 }', "services.a.backoff.max_s: must be a finite "
                                                "number at least 0, got -1"),
    ('command = "x"\nbackoff = { reset_after_s = -1 }', "services.a.backoff.reset_after_s: "
                                                        "must be a finite number at least 0, "
                                                        "got -1"),
    ('command = "x"\ndepends_on = "x"', 'services.a.depends_on: must be an array of strings, '
                                        'got string "x"'),
    ('command = "x"\ndepends_on = ["ghost"]', 'services.a.depends_on: unknown service "ghost" '
                                              '(services in this file: a, b)'),
])
def test_service_fields_give_the_whole_message(service, message):
    msg = refuse("[services.a]\n" + service + '\n[services.b]\ncommand = "x"\n')
    assert msg.split(": ", 1)[1] == message, msg
    assert len(msg.splitlines()) == 1


def test_a_cycle_is_reported_once_whatever_the_repeated_dependencies():
    msg = refuse('[services.a]\ncommand = "x"\ndepends_on = ["b"]\n'
                 '[services.b]\ncommand = "x"\ndepends_on = ["a", "a"]\n')
    assert msg == "bad.toml, line 3: services.a.depends_on: dependency cycle: a -> b -> a"


def test_errors_at_the_end_of_the_document_and_no_services():
    """tomllib gives no line for an error at the end of the document: the file is named."""
    assert refuse('[services.a]\ncommand = "x"\nx = [1,\n') == (
        "bad.toml: not valid TOML: Invalid value (at end of document)")
    assert refuse("[services]\n") == ("bad.toml, line 1: services: no services: add at least "
                                      "one [services.<name>] table")
    assert refuse('name = "t"\n') == ("bad.toml: services: missing: a stack needs at least one "
                                      "[services.<name>] table")


@pytest.mark.parametrize(("text", "message"), [
    ('[services]\na = 3\n', "bad.toml, line 2: services.a: must be a table, got integer 3"),
    ('zenoh = 3\n[services.a]\ncommand = "x"\n',
     "bad.toml, line 1: zenoh: must be a table, got integer 3"),
    ('[services.a]\nargs = ["y"]\n', "bad.toml, line 1: services.a.command: missing: every "
                                     'service needs a command (a list of strings, or a string '
                                     'such as "python -m x")'),
    ('[zenoh]\nlisten = ["tcp/127.0.0.1"]\n[services.a]\ncommand = "x"\n',
     "bad.toml, line 2: zenoh.listen: endpoint 'tcp/127.0.0.1' is not of the form "
     "<proto>/<host>:<port>"),
    ('[services.a]\ncommand = "x"\nenv = { A = true, B = "{nope}", C = [1] }\n',
     "bad.toml, line 3: services.a.env.A: an environment value must be a string or a number, "
     "got boolean true\n"
     "bad.toml, line 3: services.a.env.B: unknown placeholder {nope}" + KNOWN + "\n"
     "bad.toml, line 3: services.a.env.C: an environment value must be a string or a number, "
     "got array [1]"),
])
def test_more_whole_messages(text, message):
    assert refuse(text) == message


def test_a_bad_vehicle_name_says_why():
    msg = refuse('vehicle = "UAV 1"\n[services.a]\ncommand = "x"\n')
    assert msg == ("bad.toml, line 1: vehicle: vehicle id 'UAV 1' must match "
                   "^[a-z0-9][a-z0-9_-]*$ (no '/', '*', '$', '#')")


def test_a_text_without_a_path_is_named_stack():
    with pytest.raises(StackError) as info:
        parse_stack('[services.a]\nrestart = "x"\n')
    assert str(info.value).startswith("<stack>, line 1: services.a.command: missing")


def test_zero_restarts_is_allowed():
    stack = parse_stack('[services.a]\ncommand = "x"\nmax_restarts = 0\n')
    assert stack.services["a"].max_restarts == 0


def test_lines_of_arrays_and_strings_across_lines_are_not_keys():
    """An item of a multi-line array, or a line of a multi-line string (also after an `=`
    without spaces), that reads like a key is not taken for one."""
    text = textwrap.dedent('''\
        [t]
        command = [
          "env",  # a [ in a comment
          [2],
          "name"
        ]
        doc="""
        first line
        name = "inside"
        """
        env = 1
        name = 2
    ''')
    index = st.LineIndex(text)
    assert index.line_of(("t", "command")) == 2
    assert index.line_of(("t", "env")) == 11
    assert index.line_of(("t", "name")) == 12


TWO_VEHICLES = """
    vehicle = "uav1"
    [env]
    WHO = "{vehicle}/{service}"
    [services.uav-sim]
    command = "{python} -m activeteleop run uav-sim"
    [services.uav-sim-2]
    command = ["{python}", "-m", "activeteleop", "run", "uav-sim"]
    args = ["--config", "{stack_dir}/{vehicle}.toml"]
    vehicle = "uav2"
    service = "uav-sim"
    env = { OWN = "{vehicle}-{service}" }
    cwd = "run/{vehicle}"
    [services.vision-2]
    command = "{python} -m activeteleop run vision"
    vehicle = "uav2"
    service = "vision"
    depends_on = ["uav-sim-2"]
    [services.helper]
    command = "x {vehicle}"
    vehicle = "uav3"
    ready = "started"
"""


def test_services_on_several_vehicles_each_with_its_own_vehicle_and_service(tmp_path):
    stack = parse_stack(textwrap.dedent(TWO_VEHICLES), tmp_path / "fleet.toml")
    sim, sim2 = stack.services["uav-sim"], stack.services["uav-sim-2"]
    vision2, helper = stack.services["vision-2"], stack.services["helper"]
    assert stack.vehicle == "uav1"
    assert (sim.vehicle, sim.service) == ("uav1", "uav-sim")          # the defaults
    assert (sim2.vehicle, sim2.service) == ("uav2", "uav-sim")
    assert (vision2.vehicle, vision2.service) == ("uav2", "vision")
    assert (helper.vehicle, helper.service) == ("uav3", "helper")
    assert stack.vehicles == ("uav1", "uav2", "uav3")
    assert sim2.liveliness_key() == "activeteleop/v1/uav2/uav-sim/alive"
    assert sim2.liveliness_key("0a1b2c3d") == "activeteleop/v1/uav2/uav-sim/alive/0a1b2c3d"
    assert sim.liveliness_key() == "activeteleop/v1/uav1/uav-sim/alive"
    # {vehicle} is the service's own vehicle, {service} the name of its table, everywhere
    assert [stack.expand(sim2, part, None) for part in sim2.command] == [
        sys.executable, "-m", "activeteleop", "run", "uav-sim", "--config",
        f"{tmp_path}/uav2.toml"]
    assert stack.expand(sim2, sim2.env["OWN"], None) == "uav2-uav-sim-2"
    assert stack.expand(sim2, stack.env["WHO"], None) == "uav2/uav-sim-2"
    assert stack.expand(sim, stack.env["WHO"], None) == "uav1/uav-sim"
    assert stack.expand(sim2, sim2.cwd, None) == "run/uav2"
    assert stack.expand(helper, helper.command[1], None) == "uav3"


def test_a_stack_of_one_vehicle_is_the_stacks_vehicle_alone():
    stack = parse_stack('vehicle = "uav5"\n[services.a]\ncommand = "x"\n')
    assert stack.vehicles == ("uav5",)
    assert (stack.services["a"].vehicle, stack.services["a"].service) == ("uav5", "a")


@pytest.mark.parametrize(("field", "value", "message"), [
    ("vehicle", '"UAV 2"', "services.b.vehicle: vehicle id 'UAV 2' must match "
                           "^[a-z0-9][a-z0-9_-]*$ (no '/', '*', '$', '#')"),
    ("vehicle", '"uav/2"', "services.b.vehicle: vehicle id 'uav/2' must match "
                           "^[a-z0-9][a-z0-9_-]*$ (no '/', '*', '$', '#')"),
    ("vehicle", "2", "services.b.vehicle: must be a string, got integer 2"),
    ("service", '"uav sim"', "services.b.service: service 'uav sim' must match "
                             "^[a-z0-9][a-z0-9_-]*$ (no '/', '*', '$', '#')"),
    ("service", '""', "services.b.service: service '' must match "
                      "^[a-z0-9][a-z0-9_-]*$ (no '/', '*', '$', '#')"),
    ("service", '"uav-sim/state"', "services.b.service: service 'uav-sim/state' must match "
                                   "^[a-z0-9][a-z0-9_-]*$ (no '/', '*', '$', '#')"),
    ("service", "[]", "services.b.service: must be a string, got array []"),
])
def test_a_bad_vehicle_or_service_of_a_service_names_the_field_and_its_line(field, value,
                                                                            message):
    msg = refuse(f"""
        vehicle = "uav1"
        [services.a]
        command = "x"
        [services.b]
        command = "x"
        {field} = {value}
    """)
    assert msg == "bad.toml, line 6: " + message


def test_two_services_with_the_same_vehicle_and_service_are_refused():
    msg = refuse("""
        [services.uav-sim]
        command = "x"
        [services.uav-sim-2]
        command = "x"
        service = "uav-sim"
        [services.c]
        command = "x"
        vehicle = "uav2"
        service = "cam"
        [services.d]
        command = "x"
        vehicle = "uav2"
        service = "cam"
        ready = "started"
        [services.e]
        command = "x"
        vehicle = "uav2"
        service = "e"
    """)
    assert msg.splitlines() == [
        'bad.toml, line 5: services.uav-sim-2.service: vehicle "uav1" and service "uav-sim" are '
        "also those of services.uav-sim: their keys and liveliness tokens "
        "(activeteleop/v1/uav1/uav-sim/alive) would be the same; give one of them another "
        "vehicle or service",
        'bad.toml, line 13: services.d.service: vehicle "uav2" and service "cam" are also those '
        "of services.c: their keys and liveliness tokens (activeteleop/v1/uav2/cam/alive) would "
        "be the same; give one of them another vehicle or service"]
    # the same service on other vehicles is what a fleet is
    ok = parse_stack('[services.a]\ncommand = "x"\n[services.a2]\ncommand = "x"\n'
                     'vehicle = "uav2"\nservice = "a"\n')
    assert [s.liveliness_key() for s in ok.services.values()] == [
        "activeteleop/v1/uav1/a/alive", "activeteleop/v1/uav2/a/alive"]


def test_a_name_that_is_no_token_service_needs_a_service_field_to_be_ready_by_its_token():
    msg = refuse('[services.-a]\ncommand = "x"\n')
    assert msg == ("bad.toml, line 1: services.-a: service '-a' must match "
                   "^[a-z0-9][a-z0-9_-]*$ (no '/', '*', '$', '#'): the name of a service ready "
                   "by its liveliness token is the <service> of the token's key, unless its "
                   "service field names another")
    parse_stack('[services.-a]\ncommand = "x"\nready = "started"\n')
    parse_stack('[services.-a]\ncommand = "x"\nservice = "a"\n')
