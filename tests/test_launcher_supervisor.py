"""The launcher with real processes over Zenoh on 127.0.0.1 (free ports), bounded in time.

The services are a small Python script written into tmp_path and run with sys.executable: it
declares its liveliness token (unless told not to), can publish or subscribe, crash, exit, or
ignore SIGINT and SIGTERM (with a grandchild in its process group that does the same).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from activeteleop.protocol import keys
from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.launcher import supervisor as supervisor_module
from activeteleop.tools.launcher import up
from activeteleop.tools.launcher.stack import StackError, load_stack
from activeteleop.tools.launcher.supervisor import Supervisor, become_subreaper

# an exception in one of the launcher's threads (a log reader, a Zenoh callback) is a failure
pytestmark = pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")

SERVICE = r'''
import argparse, os, signal, subprocess, sys, time

p = argparse.ArgumentParser()
p.add_argument("--delay", type=float, default=0.0)  # before the token
p.add_argument("--no-token", action="store_true")
p.add_argument("--plain-token", action="store_true")  # .../alive, without the instance nonce
p.add_argument("--exit", type=int, default=None)
p.add_argument("--after", type=float, default=0.0)  # before the exit
p.add_argument("--stubborn", action="store_true")
p.add_argument("--stubborn-child", action="store_true")  # only its grandchild ignores signals
p.add_argument("--where", action="store_true")  # print the working folder and stdin
p.add_argument("--spawn", action="store_true")  # a grandchild that sleeps
p.add_argument("--pub", default=None)
p.add_argument("--sub", default=None)
p.add_argument("--orphan", type=float, default=None)  # a grandchild in its own session
p.add_argument("--odd", action="store_true")  # CRLF and invalid UTF-8 on stdout
p.add_argument("--kill-self", type=float, default=None)  # SIGKILL itself after this delay
p.add_argument("--token-service", default=None)  # its token's <service> (default: its name)
p.add_argument("--say-vehicle", action="store_true")
a = p.parse_args()
if a.odd:
    sys.stdout.buffer.write(b"crlf line\r\nbad \xff byte\n\nafter\nspaces \t \nends in X\n"
                            + b"x" * 70000 + b"\n")
    sys.stdout.flush()
if a.where:
    print(f"cwd {os.getcwd()} stdin {sys.stdin.read()!r} nice {os.nice(0)}", flush=True)
if a.say_vehicle:
    print(f"vehicle {os.environ['ACTIVETELEOP_VEHICLE']}", flush=True)
name = os.environ["ACTIVETELEOP_SERVICE"]
print(f"hello from {name} pid {os.getpid()} "
      f"connect {os.environ['ACTIVETELEOP_ZENOH_CONNECT']}", flush=True)
if a.stubborn_child:
    child = subprocess.Popen([sys.executable, "-c",
        "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
        "signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print('grandchild ignores signals', flush=True); time.sleep(60)"])
    print(f"grandchild pid {child.pid}", flush=True)
if a.stubborn:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    child = subprocess.Popen([sys.executable, "-c",
        "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); "
        "signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"])
    print(f"grandchild pid {child.pid}", flush=True)
if a.spawn:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    print(f"grandchild pid {child.pid}", flush=True)
if a.orphan is not None:
    child = subprocess.Popen([sys.executable, "-c", f"import time; time.sleep({a.orphan})"],
                             start_new_session=True)
    print(f"orphan pid {child.pid}", flush=True)
time.sleep(a.delay)
session = None
if not a.no_token or a.pub or a.sub:
    from activeteleop.services.runtime import zenoh_config
    from activeteleop.protocol import keys
    session = zenoh_config.open_session()
    if a.sub:
        def got(sample):
            print(f"got {sample.payload.to_string()} on {sample.key_expr}", flush=True)
        sub = session.declare_subscriber(a.sub, got)
    if not a.no_token:
        vehicle = os.environ["ACTIVETELEOP_VEHICLE"]
        instance = None if a.plain_token else os.environ["ACTIVETELEOP_INSTANCE"]
        token = session.liveliness().declare_token(
            keys.liveliness_key(vehicle, a.token_service or name, instance))
        print("token declared", file=sys.stderr, flush=True)
if a.kill_self is not None:
    time.sleep(a.kill_self)
    os.kill(os.getpid(), signal.SIGKILL)
if a.exit is not None:
    time.sleep(a.after)
    print(f"exiting with {a.exit}", flush=True)
    os._exit(a.exit)
try:
    i = 0
    while True:
        if a.pub:
            session.put(a.pub, f"ping {i}")
            i += 1
        time.sleep(0.05)
except KeyboardInterrupt:
    print("interrupted, bye", flush=True)
    if session is not None:
        session.close()
'''

HEADER = """
name = "test"
vehicle = "uav9"
[zenoh]
listen = ["tcp/127.0.0.1:0"]
[shutdown]
sigint_s = 3.0
sigterm_s = 2.0
sigkill_s = 3.0
"""


def service(name: str, *args: str, extra: str = "") -> str:
    argv = ", ".join(json.dumps(a) for a in ["{python}", "{stack_dir}/svc.py", *args])
    return f"[services.{name}]\ncommand = [{argv}]\n{textwrap.dedent(extra)}\n"


def write_stack(tmp_path: Path, *services: str, header: str = HEADER) -> Path:
    (tmp_path / "svc.py").write_text(SERVICE)
    path = tmp_path / "stack.toml"
    path.write_text(header + "\n" + "\n".join(services))
    return path


class Lines:
    """Collects the launcher's output lines (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lines: list[str] = []

    def __call__(self, line: str) -> None:
        with self._lock:
            self._lines.append(line)

    @property
    def all(self) -> list[str]:
        with self._lock:
            return list(self._lines)

    def of(self, service: str) -> list[str]:
        prefix = f"[{service}]"
        return [ln[len(prefix):].lstrip(" ") for ln in self.all if ln.startswith(prefix + " ")]


def wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def pid_alive(pid: int) -> bool:
    """Whether `pid` is a process that is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode("ascii", "replace")
    except FileNotFoundError:
        return False
    return stat[stat.rfind(")") + 2:].split()[0] not in "ZX"


def assert_all_dead(pids: list[int]) -> None:
    alive = [pid for pid in pids if pid_alive(pid)]
    for pid in alive:  # never leave anything behind, even when the test fails
        os.kill(pid, signal.SIGKILL)
    assert not alive, f"processes left alive: {alive}"


@contextmanager
def supervised(path: Path, duration_s: float | None = None) -> Iterator[tuple[Supervisor, Lines,
                                                                           dict]]:
    """Run a Supervisor in a thread; on leaving, stop it, join it and check nothing survives.

    Services inherit an ignored SIGINT from the process that starts them (mutmut's workers
    ignore it), and would then not stop on the launcher's SIGINT. `activeteleop up` installs
    its own handler, so its services always start with the default; here the test does."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    lines = Lines()
    sup = Supervisor(load_stack(path), echo=lines)
    result: dict = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", sup.run(duration_s)))
    thread.start()
    try:
        yield sup, lines, result
    finally:
        sup.request_stop("test over")
        thread.join(timeout=20)
        pids = [pid for ps in sup.pids.values() for pid in ps]
        pids += [int(m) for ln in lines.all for m in re.findall(r"grandchild pid (\d+)", ln)]
        assert_all_dead(pids)
        assert not thread.is_alive(), "the supervisor did not stop"


def finish(result: dict, timeout: float) -> int:
    wait_for(lambda: "code" in result, timeout, "the supervisor to finish")
    return result["code"]


def only(sup: Supervisor, service: str, kind: str):
    events = sup.events_of(service, kind)
    assert len(events) == 1, (service, kind, events)
    return events[0]


def test_dependency_order_readiness_log_prefixes_and_the_mesh(tmp_path):
    path = write_stack(
        tmp_path,
        service("a", "--delay", "0.8", "--pub", "activeteleop/v1/uav9/a/ping"),
        service("b", "--sub", "activeteleop/v1/uav9/a/ping", extra='depends_on = ["a"]'),
        service("c", "--no-token", extra='depends_on = ["b"]\nready = "started"'),
    )
    with supervised(path) as (sup, lines, result):
        wait_for(lambda: any(ln.startswith("hello from c") for ln in lines.of("c")) and
                 any(ln.startswith("got ping") for ln in lines.of("b")), 10, "c and a ping")
        sup.request_stop("enough")
        assert finish(result, 10) == 0
    start_a, ready_a = only(sup, "a", "start"), only(sup, "a", "ready")
    start_b, ready_b = only(sup, "b", "start"), only(sup, "b", "ready")
    start_c, ready_c = only(sup, "c", "start"), only(sup, "c", "ready")
    assert ready_a.t >= start_a.t + 0.8  # a declares its token after 0.8 s ...
    assert start_b.t >= ready_a.t  # ... and b starts only once it is seen
    assert start_c.t >= ready_b.t
    assert ready_c.detail["how"] == "process started" and ready_c.t - start_c.t < 0.1
    instance = start_a.detail["instance"]
    assert re.fullmatch("[0-9a-f]{8}", instance)
    assert ready_a.detail["how"] == f"token activeteleop/v1/uav9/a/alive/{instance} seen"
    assert len({only(sup, n, "start").detail["instance"] for n in "abc"}) == 3
    # every line of a child carries its prefix, stderr included
    for name in ("a", "b", "c"):
        hello = [ln for ln in lines.of(name) if ln.startswith(f"hello from {name}")]
        assert len(hello) == 1, "\n".join(lines.all)
        # services connect to the launcher's loopback endpoint, a free port picked at start
        assert hello[0].endswith(f"connect {sup.endpoints[0]}")
    assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", sup.endpoints[0])
    assert "token declared" in lines.of("a") and "token declared" in lines.of("b")
    assert "interrupted, bye" in lines.of("b")
    assert all(ln.startswith("[") for ln in lines.all)
    width = len("[launcher]")  # the longest name: every text starts one space after it
    assert any(ln.startswith("[a]" + " " * (width - 3) + " hello from a") for ln in lines.all)
    assert sup.restart_counts == {"a": 0, "b": 0, "c": 0}
    assert only(sup, "launcher", "stop").detail["reason"] == "enough"
    assert lines.of("launcher")[0] == (f"stack test (vehicle uav9): zenoh on {sup.endpoints[0]}; "
                                       "services in order: a, b, c")
    svc = str(tmp_path / "svc.py")
    assert start_c.detail["argv"] == [sys.executable, svc, "--no-token"]
    for name, start in (("a", start_a), ("b", start_b), ("c", start_c)):
        assert only(sup, name, "signal").detail == {"signal": "SIGINT", "pid": start.detail["pid"]}
    # they stopped on SIGINT: nothing was left in their groups to kill, all of them exited
    assert not sup.events_of(kind="leftovers-killed")
    states = {"a": "exited", "b": "exited", "c": "exited"}
    assert sup.states == states
    assert only(sup, "launcher", "stopped").detail == {"code": 0, "stuck": [], "states": states}
    # the launcher's session is closed: its port is free again
    port = int(sup.endpoints[0].rsplit(":", 1)[1])
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(("127.0.0.1", port))
        probe.listen()


def test_on_failure_restarts_with_backoff_up_to_max_restarts(tmp_path):
    path = write_stack(
        tmp_path,
        service("steady"),
        service("crasher", "--no-token", "--exit", "3", extra="""
            restart = "on-failure"
            ready = "started"
            max_restarts = 3
            backoff = { initial_s = 0.2, factor = 2.0, max_s = 0.5 }
        """),
    )
    with supervised(path, duration_s=20) as (sup, lines, result):
        assert finish(result, 15) == 1  # it gave up: a failure of the stack
    assert sup.restart_counts == {"steady": 0, "crasher": 3}
    assert len(sup.pids["crasher"]) == 4 and len(set(sup.pids["crasher"])) == 4
    starts = sup.events_of("crasher", "start")
    exits = sup.events_of("crasher", "exit")
    assert [e.detail["code"] for e in exits] == [3, 3, 3, 3]
    assert [e.detail["attempt"] for e in starts] == [0, 1, 2, 3]
    scheduled = [e.detail["delay_s"] for e in sup.events_of("crasher", "restart-scheduled")]
    assert scheduled == pytest.approx([0.2, 0.4, 0.5])
    for delay, ended, restarted in zip(scheduled, exits[:-1], starts[1:], strict=True):
        assert delay - 0.01 <= restarted.t - ended.t < delay + 0.5
    assert only(sup, "crasher", "gave-up").detail["restarts"] == 3
    assert "after 3 restarts" in sup.stop_reason
    assert lines.of("crasher").count("exiting with 3") == 4
    said = [ln for ln in lines.of("launcher") if ln.startswith("started crasher")]
    assert [re.sub(r"pid \d+", "pid N", ln) for ln in said] == [
        "started crasher: pid N", "started crasher (restart 1): pid N",
        "started crasher (restart 2): pid N", "started crasher (restart 3): pid N"]
    assert sup.states == {"steady": "exited", "crasher": "failed"}
    # the rest of the stack was shut down, not restarted
    assert only(sup, "steady", "signal").detail["signal"] == "SIGINT"
    assert len(sup.pids["steady"]) == 1


@pytest.mark.parametrize("reset_after_s", [0.3, 30.0])
def test_a_run_longer_than_reset_after_s_resets_the_restart_count(tmp_path, reset_after_s):
    """max_restarts counts consecutive quick failures: a service that ran for reset_after_s
    before failing starts again from restart 1, so with runs of 0.6 s it is restarted past
    max_restarts = 1 when reset_after_s = 0.3 s, and given up on after one restart when it is
    30 s."""
    path = write_stack(tmp_path, service("crasher", "--no-token", "--exit", "3", "--after",
                                         "0.6", extra=f"""
        restart = "on-failure"
        ready = "started"
        max_restarts = 1
        backoff = {{ initial_s = 0.1, factor = 4.0, max_s = 2.0, reset_after_s = {reset_after_s} }}
    """))
    assert load_stack(path).services["crasher"].backoff.reset_after_s == reset_after_s
    with supervised(path, duration_s=4.0) as (sup, _lines, result):
        code = finish(result, 15)
    attempts = [e.detail["attempt"] for e in sup.events_of("crasher", "restart-scheduled")]
    if reset_after_s < 0.6:
        assert code == 0                                  # the duration ended the stack
        assert len(attempts) >= 3 and set(attempts) == {1}
        assert not sup.events_of("crasher", "gave-up")
        delays = [e.detail["delay_s"] for e in sup.events_of("crasher", "restart-scheduled")]
        assert delays == pytest.approx([0.1] * len(delays))  # never backed off further
    else:
        assert code == 1 and attempts == [1]
        assert only(sup, "crasher", "gave-up").detail["restarts"] == 1


def test_never_restart_failure_stops_the_stack_and_exit_0_is_final(tmp_path):
    path = write_stack(
        tmp_path,
        service("once", "--exit", "0", "--after", "0.1", extra='restart = "on-failure"'),
        service("fragile", "--exit", "4", "--after", "1.0", extra='depends_on = ["once"]'),
    )
    with supervised(path, duration_s=20) as (sup, lines, result):
        assert finish(result, 10) == 1
    assert len(sup.pids["once"]) == 1 and len(sup.pids["fragile"]) == 1
    assert not sup.events_of(kind="restart-scheduled")
    assert [e.detail["code"] for e in sup.events_of("once", "exit")] == [0]
    assert "fragile failed (exit 4) and its restart policy is never" in sup.stop_reason
    assert sup.states == {"once": "exited", "fragile": "failed"}


def test_what_an_exited_service_leaves_in_its_process_group_is_killed(tmp_path):
    path = write_stack(tmp_path, service("steady"),
                       service("parent", "--spawn", "--exit", "0", "--after", "0.3"))
    with supervised(path, duration_s=20) as (sup, lines, result):
        wait_for(lambda: sup.events_of("parent", "leftovers-killed"), 10, "the leftovers")
        grandchild = [int(m) for ln in lines.of("parent")
                      for m in re.findall(r"grandchild pid (\d+)", ln)]
        assert len(grandchild) == 1
        wait_for(lambda: not pid_alive(grandchild[0]), 2, "the grandchild to die")
        assert "code" not in result  # the stack goes on
    assert [e.detail["code"] for e in sup.events_of("parent", "exit")] == [0]
    (start,) = sup.events_of("parent", "start")
    assert only(sup, "parent", "leftovers-killed").detail == {"pgid": start.detail["pid"]}
    assert sup.events_of("parent", "exit")[0].detail["pid"] == start.detail["pid"]
    said = [ln for ln in lines.of("launcher") if ln.startswith("parent (pid")]
    assert len(said) == 1 and re.fullmatch(
        rf"parent \(pid {start.detail['pid']}\) exited with code 0 after \d+\.\d\d s; "
        "killed the rest of its process group", said[0])


def test_a_stack_whose_services_all_exit_0_is_done(tmp_path):
    path = write_stack(tmp_path, service("a", "--no-token", "--exit", "0",
                                         extra='ready = "started"'),
                       service("b", "--exit", "0", "--after", "0.2"))
    with supervised(path, duration_s=20) as (sup, lines, result):
        assert finish(result, 10) == 0
    assert sup.stop_reason == "every service has exited with code 0"
    assert not sup.events_of(kind="signal")
    assert only(sup, "launcher", "stopped").detail == {
        "code": 0, "stuck": [], "states": {"a": "exited", "b": "exited"}}


def test_a_dependency_that_is_never_ready_stops_the_stack(tmp_path):
    path = write_stack(tmp_path, service("mute", "--no-token", extra="ready_timeout_s = 0.8"),
                       service("waiter", extra='depends_on = ["mute"]'))
    with supervised(path, duration_s=20) as (sup, lines, result):
        assert finish(result, 10) == 1
    assert not sup.pids["waiter"]
    timeout = only(sup, "mute", "ready-timeout")
    assert 0.8 <= timeout.t < 1.5 and timeout.detail == {"timeout_s": 0.8}
    assert sup.states == {"mute": "exited", "waiter": "not started"}
    assert sup.stop_reason == "mute was not ready within 0.8 s and waiter depends on it"
    instance = only(sup, "mute", "start").detail["instance"]
    assert any(f"token activeteleop/v1/uav9/mute/alive/{instance} not seen" in ln
               for ln in lines.of("launcher"))


def test_a_command_that_cannot_start(tmp_path):
    """A command that cannot be run fails like a service that exits with 127, restarts
    included, and says why."""
    path = write_stack(tmp_path, '[services.ghost]\ncommand = ["/nonexistent/ghost"]\n')
    with supervised(path, duration_s=20) as (sup, lines, result):
        assert finish(result, 10) == 1
    error = only(sup, "ghost", "spawn-error").detail
    assert error["argv"] == ["/nonexistent/ghost"] and "No such file" in error["error"]
    assert "ghost failed (exit 127)" in sup.stop_reason
    assert sup.states == {"ghost": "failed"} and sup.pids == {"ghost": []}
    assert any(ln.startswith("cannot start ghost: ") for ln in lines.of("launcher"))
    path.write_text(path.read_text() + 'restart = "on-failure"\nmax_restarts = 2\n'
                    'backoff = { initial_s = 0.05 }\n')
    with supervised(path, duration_s=20) as (sup, lines, result):
        assert finish(result, 10) == 1
    assert len(sup.events_of("ghost", "spawn-error")) == 3
    assert only(sup, "ghost", "gave-up").detail == {"restarts": 2}
    assert sup.states == {"ghost": "failed"}


def test_a_dependency_that_exits_before_it_was_ready_stops_its_dependents(tmp_path):
    """A dependency that exits with code 0 without ever being ready will never be: whoever
    waits for it cannot start, even when its other dependencies are ready."""
    path = write_stack(tmp_path, service("steady", "--no-token", extra='ready = "started"'),
                       service("quitter", "--no-token", "--exit", "0"),
                       service("waiter", extra='depends_on = ["steady", "quitter"]'))
    with supervised(path, duration_s=20) as (sup, lines, result):
        assert finish(result, 10) == 1
    assert sup.stop_reason == ("waiter cannot start: its dependency quitter exited before it "
                               "was ready")
    assert only(sup, "launcher", "stop").detail["code"] == 1
    assert sup.states == {"steady": "exited", "quitter": "exited", "waiter": "not started"}


def test_a_dependency_that_was_ready_and_exited_0_is_still_satisfied(tmp_path):
    """A one-shot dependency (ready, then done with code 0) lets its dependents start later,
    once their other dependencies are ready."""
    path = write_stack(tmp_path, service("setup", "--no-token", "--exit", "0",
                                         extra='ready = "started"'),
                       service("slow", "--delay", "2.0"),
                       service("user", extra='depends_on = ["setup", "slow"]'))
    with supervised(path) as (sup, lines, result):
        wait_for(lambda: sup.events_of("user", "ready"), 15, "user to be ready")
        assert sup.states == {"setup": "exited", "slow": "running", "user": "running"}
    assert only(sup, "setup", "exit").t < only(sup, "user", "start").t
    assert only(sup, "slow", "ready").t <= only(sup, "user", "start").t


def test_a_dependency_in_backoff_holds_its_dependents_and_a_stop_does_not_wait_for_it(
        tmp_path):
    """While a dependency waits for its restart it is not ready, even if it was before: its
    dependents wait. A stop meanwhile ends the stack at once; the one that failed is "failed"
    and the one that never started "not started"."""
    path = write_stack(tmp_path,
                       service("crasher", "--no-token", "--exit", "3", extra="""
                           ready = "started"
                           restart = "on-failure"
                           backoff = { initial_s = 30.0 }
                       """),
                       service("slow", "--delay", "0.5"),
                       service("user", extra='depends_on = ["crasher", "slow"]'))
    with supervised(path) as (sup, lines, result):
        wait_for(lambda: sup.events_of("slow", "ready") and
                 sup.events_of("crasher", "restart-scheduled"), 15, "slow and a restart")
        time.sleep(0.3)
        assert sup.states == {"crasher": "backoff", "slow": "running", "user": "waiting"}
        t_stop = time.monotonic()
        sup.request_stop("enough")
        assert finish(result, 10) == 0
        assert time.monotonic() - t_stop < 5
    assert sup.states == {"crasher": "failed", "slow": "exited", "user": "not started"}
    assert not sup.pids["user"] and len(sup.pids["crasher"]) == 1


def test_a_group_whose_leader_exits_on_sigint_is_escalated_until_it_is_empty(tmp_path):
    """The leader stops on SIGINT, but its grandchild ignores SIGINT and SIGTERM: the group
    still lives, so it gets SIGTERM and then SIGKILL."""
    header = HEADER.replace("sigint_s = 3.0", "sigint_s = 0.3").replace("sigterm_s = 2.0",
                                                                         "sigterm_s = 0.3")
    path = write_stack(tmp_path, service("parent", "--stubborn-child"), header=header)
    with supervised(path) as (sup, lines, result):
        # the grandchild's stdout and the leader's stderr share one pipe, unbuffered: another
        # write can land between its text and its newline, so look for the text in any line
        wait_for(lambda: sup.events_of("parent", "ready") and
                 any("grandchild ignores signals" in ln for ln in lines.of("parent")), 15,
                 "the grandchild")
        sup.request_stop("enough")
        assert finish(result, 10) == 0
    assert [e.detail["signal"] for e in sup.events_of("parent", "signal")] == [
        "SIGINT", "SIGTERM", "SIGKILL"]
    assert [e.detail["code"] for e in sup.events_of("parent", "exit")] == [0]
    assert sup.states == {"parent": "exited"}
    grandchild = [int(m) for ln in lines.of("parent")
                  for m in re.findall(r"grandchild pid (\d+)", ln)]
    assert_all_dead(grandchild)


def test_a_service_runs_in_its_folder_and_never_reads_the_launchers_stdin(tmp_path):
    """cwd is relative to the stack file; stdin is /dev/null, whatever the launcher's is."""
    (tmp_path / "work").mkdir()
    path = write_stack(tmp_path, service("a", "--no-token", "--where", "--exit", "0", extra="""
        ready = "started"
        cwd = "work"
    """))
    read_end, write_end = os.pipe()
    os.write(write_end, b"typed at the launcher\n")
    os.close(write_end)
    saved_stdin = os.dup(0)
    os.dup2(read_end, 0)
    try:
        lines = Lines()
        assert Supervisor(load_stack(path), echo=lines).run(10.0) == 0
    finally:
        os.dup2(saved_stdin, 0)
        os.close(saved_stdin)
        os.close(read_end)
    assert f"cwd {tmp_path / 'work'} stdin '' nice {os.nice(0)}" in lines.of("a")


def test_a_service_with_nice_runs_at_that_much_lower_priority(tmp_path):
    """The recorder and viz of a stack yield the cores to the loops (nice = 10)."""
    path = write_stack(tmp_path, service("a", "--no-token", "--where", "--exit", "0", extra="""
        ready = "started"
        nice = 7
    """))
    lines = Lines()
    assert Supervisor(load_stack(path), echo=lines).run(10.0) == 0
    assert any(line.endswith(f" nice {min(19, os.nice(0) + 7)}") for line in lines.of("a"))


def test_shutdown_escalates_sigint_sigterm_sigkill_to_the_process_group(tmp_path):
    header = HEADER.replace("sigint_s = 3.0", "sigint_s = 0.5").replace("sigterm_s = 2.0",
                                                                         "sigterm_s = 0.5")
    path = write_stack(tmp_path, service("stubborn", "--stubborn"), service("polite"),
                       header=header)
    with supervised(path, duration_s=1.5) as (sup, lines, result):
        assert finish(result, 15) == 0
    signals = [(e.detail["signal"], e.t) for e in sup.events_of("stubborn", "signal")]
    assert [s for s, _ in signals] == ["SIGINT", "SIGTERM", "SIGKILL"]
    (_, t_int), (_, t_term), (_, t_kill) = signals
    assert 0.45 <= t_term - t_int < 1.0 and 0.45 <= t_kill - t_term < 1.0
    assert [e.detail["signal"] for e in sup.events_of("polite", "signal")] == ["SIGINT"]
    assert [e.detail["code"] for e in sup.events_of("polite", "exit")] == [0]
    assert [e.detail["code"] for e in sup.events_of("stubborn", "exit")] == [-signal.SIGKILL]
    assert only(sup, "launcher", "stopped").t - t_int < 0.5 + 0.5 + 1.0
    assert sup.stop_reason == "duration of 1.5 s elapsed"
    assert sup.states == {"stubborn": "failed", "polite": "exited"}  # killed: not a clean exit
    grandchild = [int(m) for ln in lines.of("stubborn")
                  for m in re.findall(r"grandchild pid (\d+)", ln)]
    assert len(grandchild) == 1
    assert_all_dead(grandchild + sup.pids["stubborn"] + sup.pids["polite"])


@contextmanager
def launcher_process(stack: Path, out: Path) -> Iterator[subprocess.Popen]:
    """`up(stack, None, out)` in a process of its own; killed if the test leaves it running."""
    code = ("import sys; from pathlib import Path; from activeteleop.tools.launcher import up; "
            f"sys.exit(up(Path({str(stack)!r}), None, Path({str(out)!r})))")
    launcher = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, start_new_session=True)
    try:
        yield launcher
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        launcher.stderr.close()


def read_events(out: Path) -> list[dict]:
    path = out / "events.jsonl"
    if not path.exists():
        return []
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def has_event(out: Path, service: str, kind: str, **detail) -> bool:
    return any(e["service"] == service and e["kind"] == kind
               and all(e["detail"].get(k) == v for k, v in detail.items())
               for e in read_events(out))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_the_launcher_process_stops_its_stack_on_a_signal(tmp_path, sig):
    header = HEADER.replace("sigint_s = 3.0", "sigint_s = 0.5").replace("sigterm_s = 2.0",
                                                                         "sigterm_s = 0.5")
    path = write_stack(tmp_path, service("a"), service("stubborn", "--stubborn",
                                                       extra='depends_on = ["a"]'),
                       header=header)
    out = tmp_path / "out"
    with launcher_process(path, out) as launcher:
        wait_for(lambda: has_event(out, "stubborn", "ready"), 15, "the stack to be ready")
        launcher.send_signal(sig)
        assert launcher.wait(timeout=15) == 128 + sig, launcher.stderr.read().decode()
    timeline = read_events(out)
    pids = [e["detail"]["pid"] for e in timeline if e["kind"] == "start"]
    log = (out / "launcher.log").read_text()
    pids += [int(m) for m in re.findall(r"grandchild pid (\d+)", log)]
    assert len(pids) == 3
    assert_all_dead(pids)
    stop = next(e for e in timeline if e["kind"] == "stop")
    assert stop["detail"] == {"reason": f"received {sig.name}", "code": 128 + sig}
    assert [e["detail"]["signal"] for e in timeline
            if e["kind"] == "signal" and e["service"] == "stubborn"] == [
        "SIGINT", "SIGTERM", "SIGKILL"]
    assert re.search(r"^\[a\] +hello from a", log, re.M)
    assert "hello from a" in (out / "logs" / "a.log").read_text()


def test_further_signals_hurry_the_escalation(tmp_path):
    header = HEADER.replace("sigint_s = 3.0", "sigint_s = 30").replace("sigterm_s = 2.0",
                                                                        "sigterm_s = 30")
    path = write_stack(tmp_path, service("stubborn", "--stubborn"), header=header)
    out = tmp_path / "out"
    with launcher_process(path, out) as launcher:
        wait_for(lambda: has_event(out, "stubborn", "ready"), 15, "the stack to be ready")
        t0 = time.monotonic()
        for sig in ("SIGINT", "SIGTERM"):
            launcher.send_signal(signal.SIGINT)
            wait_for(lambda s=sig: has_event(out, "stubborn", "signal", signal=s), 5, sig)
        launcher.send_signal(signal.SIGTERM)
        assert launcher.wait(timeout=10) == 128 + signal.SIGINT  # the first signal's code
        assert time.monotonic() - t0 < 5  # far from the 60 s the stages would wait
    assert has_event(out, "stubborn", "signal", signal="SIGKILL")
    assert_all_dead([e["detail"]["pid"] for e in read_events(out) if e["kind"] == "start"])


def test_up_refuses_bad_files_and_durations(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[services.a]\ncommand = "x"\nrestart = "always"\n')
    with pytest.raises(StackError, match=r"line 3: services\.a\.restart"):
        up(bad, 1.0, None)
    good = write_stack(tmp_path, service("a", extra='env = { X = "{out}" }'))
    with pytest.raises(ValueError, match="positive"):
        up(good, 0.0, tmp_path)
    with pytest.raises(StackError) as info:
        up(good, 1.0, None)
    assert str(info.value) == (f"{good}: a service uses {{out}}, which needs an output folder "
                               "(--out DIR)")


PR_SET_CHILD_SUBREAPER, PR_GET_CHILD_SUBREAPER = 36, 37


def _is_subreaper() -> bool:
    value = ctypes.c_int(-1)
    assert ctypes.CDLL(None).prctl(PR_GET_CHILD_SUBREAPER, ctypes.byref(value), 0, 0, 0) == 0
    return value.value == 1


@pytest.fixture(autouse=True)
def not_a_subreaper_after():
    """This process is no subreaper before and after each test: `up` in this process makes it
    one, and orphans of later tests (or of a test runner's other children) must not be
    re-parented to it."""
    ctypes.CDLL(None).prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)
    yield
    ctypes.CDLL(None).prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


def _zombie_children() -> list[int]:
    me = os.getpid()
    return [pid for pid, state, ppid, _ in supervisor_module._proc_table()
            if ppid == me and state == "Z"]


def test_become_subreaper_makes_this_process_the_reaper():
    assert not _is_subreaper()
    assert become_subreaper() is True
    assert _is_subreaper()


def test_become_subreaper_says_no_where_it_cannot(monkeypatch):
    monkeypatch.setattr(supervisor_module.sys, "platform", "darwin")
    assert become_subreaper() is False
    monkeypatch.undo()

    def no_libc(_name):
        raise OSError("no C library")

    monkeypatch.setattr(supervisor_module.ctypes, "CDLL", no_libc)
    assert become_subreaper() is False
    monkeypatch.undo()
    assert not _is_subreaper()


def _wait_until_zombie(pid: int) -> None:
    wait_for(lambda: any(p == pid and state == "Z"
                         for p, state, _, _ in supervisor_module._proc_table()), 5,
             f"{pid} to exit")


def test_orphan_reaping_leaves_the_services_exit_status_to_them(tmp_path):
    """A subreaper reaps the zombies re-parented to it, never a service's own: its exit code
    must still reach the supervisor."""
    path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'))
    sup = Supervisor(load_stack(path), echo=Lines())
    service_proc = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    orphan = subprocess.Popen([sys.executable, "-c", "pass"])
    _wait_until_zombie(service_proc.pid)
    _wait_until_zombie(orphan.pid)
    sup._services["a"].proc = service_proc
    sup._reap_orphans()
    assert orphan.pid not in _zombie_children()
    assert service_proc.pid in _zombie_children()
    assert service_proc.wait(timeout=5) == 3


def test_a_supervisor_that_is_no_subreaper_leaves_other_children_alone(tmp_path):
    """Embedded in a program (as here), the supervisor never waits for that program's other
    children: their exit codes stay theirs."""
    other = subprocess.Popen([sys.executable, "-c", "raise SystemExit(7)"])
    _wait_until_zombie(other.pid)
    path = write_stack(tmp_path, service("a", "--no-token", "--exit", "0", "--after", "1.2",
                                         extra='ready = "started"'))
    assert Supervisor(load_stack(path), echo=Lines()).run(10.0) == 0
    assert other.wait(timeout=5) == 7


def test_up_in_this_process_stops_on_sigint_reaps_orphans_and_restores_the_handlers(
        tmp_path, capsys):
    """`activeteleop up` in-process: its services' orphans are re-parented to it and reaped, a
    SIGINT stops the stack with 128 + 2, and the previous handlers come back."""
    path = write_stack(tmp_path, service("parent", "--no-token", "--orphan", "0.5", "--exit",
                                         "0", extra='ready = "started"'),
                       service("steady", "--no-token", extra='ready = "started"'))
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    during = {}
    looker = threading.Timer(1.0, lambda: during.setdefault("subreaper", _is_subreaper()))
    timer = threading.Timer(2.5, os.kill, (os.getpid(), signal.SIGINT))
    looker.start()
    timer.start()
    try:
        code = up(path, duration_s=20.0, out_dir=tmp_path / "out")
    finally:
        looker.cancel()
        timer.cancel()
    assert code == 128 + signal.SIGINT
    assert during == {"subreaper": True}
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    printed = capsys.readouterr().out
    orphan = int(re.search(r"orphan pid (\d+)", printed).group(1))
    assert "received SIGINT" in printed and "[steady]" in printed
    assert all(re.match(r"\[(launcher|parent|steady)\] ", ln) for ln in printed.splitlines())
    assert not pid_alive(orphan) and orphan not in _zombie_children()
    assert (tmp_path / "out" / "logs" / "parent.log").read_text().count("orphan pid") == 1
    events = [json.loads(ln) for ln in (tmp_path / "out" / "events.jsonl").read_text().splitlines()]
    assert any(e.get("kind") == "stop" for e in events)


def test_up_refuses_a_duration_that_is_not_positive(tmp_path):
    path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'))
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError, match=f"the duration must be positive, got {bad}"):
            up(path, duration_s=bad)


def test_up_takes_the_stacks_own_duration(tmp_path, capsys):
    path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'),
                       header="duration_s = 1.0\n" + HEADER)
    assert up(path) == 0
    assert "running for 1 s" in capsys.readouterr().out


def test_output_is_decoded_line_by_line_and_logged_as_written(tmp_path):
    """CRLF endings are cut (other trailing white space is kept), bytes that are not UTF-8
    become U+FFFD (the lines after them still come), and the service's log file holds a line
    saying what was started, then exactly its lines."""
    path = write_stack(tmp_path, service("talker", "--no-token", "--odd", "--exit", "0",
                                         extra='ready = "started"'))
    lines = Lines()
    sup = Supervisor(load_stack(path), echo=lines, out_dir=tmp_path / "out")
    assert sup.run(15.0) == 0
    said = lines.of("talker")
    start = said.index("crlf line")
    odd = ["crlf line", "bad \ufffd byte", "", "after", "spaces \t ", "ends in X",
           "x" * 65536, "x" * (70000 - 65536)]  # a long line comes in pieces of 64 KiB
    assert said[start:start + 8] == odd
    log = (tmp_path / "out" / "logs" / "talker.log").read_text(encoding="utf-8")
    (start_event,) = sup.events_of("talker", "start")
    header = f"--- pid {start_event.detail['pid']}: {' '.join(start_event.detail['argv'])}\n"
    assert log.startswith(header + "\n".join(odd) + "\nhello from talker")
    launcher_log = (tmp_path / "out" / "launcher.log").read_text(encoding="utf-8")
    assert launcher_log.splitlines() == lines.all


def test_events_record_readiness_tokens_and_exits(tmp_path):
    """The events name what happened with its measure: how long a service took to be ready,
    the key of its token (and its loss when it exits), its exit code or signal and run time."""
    path = write_stack(tmp_path,
                       service("a", "--exit", "0", "--after", "1.0"),
                       service("k", "--no-token", "--kill-self", "4.0",
                               extra='ready = "started"'))  # after a's exit, even under load
    lines = Lines()
    sup = Supervisor(load_stack(path), echo=lines)
    assert sup.run(20.0) == 1
    start, ready = only(sup, "a", "start"), only(sup, "a", "ready")
    assert ready.detail["after_s"] == pytest.approx(ready.t - start.t, abs=0.02)
    assert ready.detail["after_s"] > 0
    token = only(sup, "a", "token")
    assert token.detail["key"] == f"activeteleop/v1/uav9/a/alive/{start.detail['instance']}"
    exit_a = only(sup, "a", "exit")
    assert exit_a.detail["code"] == 0
    assert exit_a.detail["ran_s"] == pytest.approx(exit_a.t - start.t, abs=0.1)
    assert 1.0 <= exit_a.detail["ran_s"] < 5.0
    lost = sup.events_of("a", "token-lost")
    assert lost and lost[0].detail["key"] == token.detail["key"]
    killed = sup.events_of("k", "exit")
    assert killed and killed[0].detail["code"] == -signal.SIGKILL
    said = lines.of("launcher")
    after_k = [m for ln in said if (m := re.fullmatch(
        r"k \(pid \d+\) exited with signal SIGKILL after (\d+\.\d\d) s", ln))]
    after_a = [m for ln in said if (m := re.fullmatch(
        r"a \(pid \d+\) exited with code 0 after (\d+\.\d\d) s", ln))]
    assert len(after_k) == 1 and 4.0 <= float(after_k[0].group(1)) < 12.0
    assert len(after_a) == 1
    assert float(after_a[0].group(1)) == pytest.approx(exit_a.detail["ran_s"], abs=0.01)


ENV_STACK = """
name = "envs"
vehicle = "uav4"
[env]
COMMON = "{vehicle}-{service}"
[zenoh]
listen = ["tcp/0.0.0.0:7447", "tcp/[::]:7448", "tcp/10.1.2.3:7449"]
connect = ["tcp/10.9.9.9:7000"]
service_listen = ["tcp/127.0.0.1:0", "udp/127.0.0.1:0"]
[services.a]
command = ["{python}", "-c", "pass", "--out={out}"]
env = { OWN = "{out}/a", PYTHONUNBUFFERED = "0" }
cwd = "work/{service}"
[services.b]
command = ["x"]
cwd = "/abs/{vehicle}"
[services.c]
command = ["x"]
cwd = "{out}/{service}"
"""


def test_what_a_service_is_started_with(tmp_path, monkeypatch):
    """Its environment (identity, where to connect and listen, the output folder, the stack's
    and its own variables with placeholders expanded; PYTHONUNBUFFERED unless it sets its
    own), its argv and its working folder (relative to the stack file)."""
    path = tmp_path / "envs.toml"
    path.write_text(ENV_STACK)
    monkeypatch.setenv(zenoh_config.ENV_CONFIG, "stale.json5")
    monkeypatch.setenv(zenoh_config.ENV_OUT, "stale")
    monkeypatch.delenv("PYTHONUNBUFFERED", raising=False)
    sup = Supervisor(load_stack(path), out_dir=tmp_path / "out", echo=Lines())
    sup.endpoints = ("tcp/0.0.0.0:7447", "tcp/[::]:7448", "tcp/10.1.2.3:7449")
    assert sup.connect_endpoints() == ["tcp/127.0.0.1:7447", "tcp/[::1]:7448",
                                       "tcp/10.1.2.3:7449", "tcp/10.9.9.9:7000"]
    a, b = sup.stack.services["a"], sup.stack.services["b"]
    env_a, env_b = sup._env(a, "1a2b3c4d"), sup._env(b, "5e6f7a8b")
    out = str((tmp_path / "out").resolve())
    assert (env_a[zenoh_config.ENV_INSTANCE], env_b[zenoh_config.ENV_INSTANCE]) == \
        ("1a2b3c4d", "5e6f7a8b")
    assert env_a[zenoh_config.ENV_VEHICLE] == "uav4"
    assert (env_a[zenoh_config.ENV_SERVICE], env_b[zenoh_config.ENV_SERVICE]) == ("a", "b")
    assert env_a[zenoh_config.ENV_STACK] == "envs"
    assert env_a[zenoh_config.ENV_CONNECT] == ("tcp/127.0.0.1:7447,tcp/[::1]:7448,"
                                               "tcp/10.1.2.3:7449,tcp/10.9.9.9:7000")
    assert env_a[zenoh_config.ENV_LISTEN] == "tcp/127.0.0.1:0,udp/127.0.0.1:0"
    assert zenoh_config.ENV_CONFIG not in env_a                 # no config: not inherited
    assert env_a[zenoh_config.ENV_OUT] == out
    assert (env_a["COMMON"], env_b["COMMON"]) == ("uav4-a", "uav4-b")
    assert env_a["OWN"] == out + "/a"
    assert (env_a["PYTHONUNBUFFERED"], env_b["PYTHONUNBUFFERED"]) == ("0", "1")
    assert sup._argv(a) == [sys.executable, "-c", "pass", f"--out={out}"]
    assert sup._cwd(a) == tmp_path / "work" / "a"
    assert sup._cwd(b) == Path("/abs/uav4")
    assert sup._cwd(sup.stack.services["c"]) == Path(out) / "c"
    config = tmp_path / "peer.json5"
    config.write_text("{}")
    path.write_text(ENV_STACK.replace("[services.a]", f'config = "{config}"\n[services.a]')
                    .replace("--out={out}", "plain").replace("{out}/a", "a")
                    .replace('cwd = "{out}/{service}"', ""))
    no_out = Supervisor(load_stack(path), echo=Lines())
    env = no_out._env(no_out.stack.services["a"], "")
    assert env[zenoh_config.ENV_CONFIG] == str(config)
    assert zenoh_config.ENV_OUT not in env


def test_a_broken_output_does_not_stop_the_launcher(tmp_path):
    """A closed or broken stdout (OSError, ValueError from the echo) loses lines, not the
    stack."""
    for error in (BrokenPipeError("closed"), ValueError("I/O operation on closed file")):
        def echo(_line, error=error):
            raise error

        path = write_stack(tmp_path, service("a", "--no-token", "--exit", "0",
                                             extra='ready = "started"'))
        sup = Supervisor(load_stack(path), echo=echo)
        assert sup.run(10.0) == 0
        assert only(sup, "launcher", "stop").detail == {
            "reason": "every service has exited with code 0", "code": 0}


def _wait_for_name(pid: int, name: bytes) -> None:
    wait_for(lambda: Path(f"/proc/{pid}/comm").read_bytes().rstrip(b"\n") == name, 5,
             "the process to rename itself")


def test_the_process_table_reads_odd_names_and_skips_processes_that_vanish(monkeypatch):
    """/proc/<pid>/stat holds the process name in parentheses: a name with ') (' or bytes
    that are not ASCII must not shift the fields; a process that is gone is skipped."""
    name = "é) Z (".encode()
    child = subprocess.Popen([sys.executable, "-c", "import ctypes, time; ctypes.CDLL(None)"
                              f".prctl(15, {name!r}, 0, 0, 0); time.sleep(30)"],
                             start_new_session=True)
    try:
        _wait_for_name(child.pid, name)
        rows = {pid: rest for pid, *rest in supervisor_module._proc_table()}
        state, ppid, pgrp = rows[child.pid]
        assert state in "SR" and ppid == os.getpid() and pgrp == child.pid
        grouped = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"],
                                   process_group=0)  # its own group, in our session
        try:
            rows = {pid: rest for pid, *rest in supervisor_module._proc_table()}
            assert rows[grouped.pid][2] == grouped.pid != os.getsid(0)
        finally:
            grouped.kill()
            grouped.wait()
        listing = ["999999999", "self", str(child.pid)]
        monkeypatch.setattr(supervisor_module.os, "listdir", lambda _path: listing)
        assert [row[0] for row in supervisor_module._proc_table()] == [child.pid]
    finally:
        child.kill()
        child.wait()


def test_without_proc_a_group_is_alive_while_a_signal_reaches_it(monkeypatch):
    monkeypatch.setattr(supervisor_module, "_proc_table", lambda: None)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"],
                             start_new_session=True)
    try:
        assert supervisor_module.group_alive(child.pid) is True
        time.sleep(0.2)
        assert child.poll() is None  # the probe is signal 0: it reaches the group, harmless
    finally:
        child.kill()
        child.wait()
    assert supervisor_module.group_alive(child.pid) is False

    def not_allowed(_pgid, _sig):
        raise PermissionError("another user's group")

    monkeypatch.setattr(supervisor_module.os, "killpg", not_allowed)
    assert supervisor_module.group_alive(12345) is True  # it exists, we may not signal it


def test_the_launchers_session_is_opened_from_the_stacks_zenoh_table(tmp_path, monkeypatch):
    """listen, connect and the base config file go to the session; a session that cannot be
    opened fails the stack with the reason."""
    config = tmp_path / "peer.json5"
    config.write_text("{}")
    header = HEADER.replace('listen = ["tcp/127.0.0.1:0"]',
                            'listen = ["tcp/127.0.0.1:0"]\nconnect = ["tcp/127.0.0.1:9"]\n'
                            f'config = "{config}"')
    path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'),
                       header=header)
    seen = {}

    def refuse(**kwargs):
        seen.update(kwargs)
        raise RuntimeError("no network here")

    monkeypatch.setattr(zenoh_config, "peer_config", refuse)
    lines = Lines()
    sup = Supervisor(load_stack(path), echo=lines)
    assert sup.run(5.0) == 1
    assert seen["connect"] == ("tcp/127.0.0.1:9",) and seen["base_file"] == config
    assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", seen["listen"][0])
    assert "cannot open the Zenoh session: no network here" in lines.of("launcher")
    assert sup.stop_reason == "no Zenoh session"


def test_a_stop_request_without_reason_is_a_clean_stop(tmp_path):
    header = HEADER.replace('listen = ["tcp/127.0.0.1:0"]',
                            'listen = ["tcp/127.0.0.1:0", "tcp/127.0.0.1:0"]')
    path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'),
                       header=header)
    with supervised(path) as (sup, lines, result):
        wait_for(lambda: sup.events_of("a", "ready"), 10, "a to start")
        sup.request_stop()
        assert finish(result, 10) == 0
    assert only(sup, "launcher", "stop").detail == {"reason": "stop requested", "code": 0}
    assert len(set(sup.endpoints)) == 2
    assert lines.of("launcher")[0] == (f"stack test (vehicle uav9): zenoh on {sup.endpoints[0]}, "
                                       f"{sup.endpoints[1]}; services in order: a")


def test_the_launcher_exits_though_an_escaped_orphan_holds_its_output(tmp_path):
    """A grandchild in a session of its own is out of reach of the process-group signals and
    keeps the service's output pipe open: the launcher still stops, after waiting at most 2 s
    for that output."""
    path = write_stack(tmp_path, service("parent", "--no-token", "--orphan", "60",
                                         extra='ready = "started"'))
    out = tmp_path / "out"
    orphans: list[int] = []
    try:
        with launcher_process(path, out) as launcher:
            wait_for(lambda: "orphan pid" in (out / "launcher.log").read_text()
                     if (out / "launcher.log").exists() else False, 15, "the orphan")
            orphans = [int(m) for m in re.findall(r"orphan pid (\d+)",
                                                  (out / "launcher.log").read_text())]
            t0 = time.monotonic()
            launcher.send_signal(signal.SIGINT)
            assert launcher.wait(timeout=15) == 128 + signal.SIGINT
            assert time.monotonic() - t0 < 12
        assert len(orphans) == 1 and pid_alive(orphans[0])  # it escaped, as it meant to
        assert has_event(out, "launcher", "stopped", code=128 + signal.SIGINT, stuck=[])
    finally:
        for pid in orphans:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_a_second_run_into_the_same_folder_keeps_the_first_runs_files(tmp_path):
    path = write_stack(tmp_path, service("a", "--no-token", "--exit", "0",
                                         extra='ready = "started"'))
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    pids = []
    for _ in range(3):
        sup = Supervisor(load_stack(path), echo=Lines(), out_dir=out)
        assert sup.run(10.0) == 0
        pids.append(sup.pids["a"][0])
    runs = [(out / "run-1", pids[0]), (out / "run-2", pids[1]), (out, pids[2])]
    for folder, pid in runs:
        assert (folder / "logs" / "a.log").read_text().startswith(f"--- pid {pid}: ")
        assert (folder / "logs" / "a.log").read_text().count("--- pid") == 1
        assert [e["detail"]["pid"] for e in read_events(folder) if e["kind"] == "start"] == [pid]
        assert (folder / "launcher.log").read_text().count("] stack test") == 1
    assert sorted(p.name for p in out.iterdir()) == [
        "events.jsonl", "launcher.log", "logs", "notes.txt", "run-1", "run-2"]
    assert f"the previous run's logs in {out} moved to {out / 'run-2'}" in \
        (out / "launcher.log").read_text()
    assert "moved to" not in (out / "run-1" / "launcher.log").read_text()


def test_an_exception_in_the_loop_stops_the_stack_as_interrupted(tmp_path):
    """A KeyboardInterrupt (or any exception) inside the loop still shuts the stack down, with
    the reason "interrupted" and code 1, and then goes on up."""
    path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'))
    lines = Lines()
    sup = Supervisor(load_stack(path), echo=lines)
    tick = sup._tick

    def tick_then_interrupt() -> None:
        tick()
        if any(ln.startswith("hello from a") for ln in lines.of("a")):
            raise KeyboardInterrupt

    sup._tick = tick_then_interrupt
    with pytest.raises(KeyboardInterrupt):
        sup.run(20.0)
    assert only(sup, "launcher", "stop").detail == {"reason": "interrupted", "code": 1}
    assert only(sup, "launcher", "stopped").detail["code"] == 1
    assert sup.states == {"a": "exited"}
    assert_all_dead(sup.pids["a"])


def test_a_group_that_outlives_sigkill_is_named(tmp_path, monkeypatch):
    """A process group that survives every stage (a process in uninterruptible sleep, or one
    of another user, simulated here) is reported, and the launcher still returns."""
    header = (HEADER.replace("sigint_s = 3.0", "sigint_s = 0.2")
              .replace("sigterm_s = 2.0", "sigterm_s = 0.2").replace("sigkill_s = 3.0",
                                                                     "sigkill_s = 0.2"))
    path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'),
                       service("b", "--no-token", extra='ready = "started"'), header=header)
    lines = Lines()
    sup = Supervisor(load_stack(path), echo=lines)
    monkeypatch.setattr(supervisor_module, "group_alive", lambda _pgid: True)
    assert sup.run(1.0) == 0
    assert [e.detail["signal"] for e in sup.events_of("a", "signal")] == [
        "SIGINT", "SIGTERM", "SIGKILL"]
    assert only(sup, "launcher", "stopped").detail["stuck"] == ["a", "b"]
    assert "could not stop: a, b" in lines.of("launcher")
    assert_all_dead(sup.pids["a"] + sup.pids["b"])


def test_event_times_are_stamped_to_a_tenth_of_a_millisecond(tmp_path):
    path = write_stack(tmp_path, service("a", "--exit", "0", "--after", "1.0"))
    sup = Supervisor(load_stack(path), echo=Lines())
    assert sup.run(10.0) == 0
    measured = [e.t for e in sup.events] + [only(sup, "a", "ready").detail["after_s"],
                                            only(sup, "a", "exit").detail["ran_s"]]
    assert all(t == round(t, 4) for t in measured)
    assert sum(t != round(t, 3) for t in measured) >= len(measured) // 2  # not coarser


def test_an_escaped_orphan_holding_the_output_delays_the_stop_by_2_s_at_most(tmp_path):
    """In-process: the stop waits for each service's output reader at most 2 s, even while a
    grandchild out of reach (another session) keeps the pipe open."""
    path = write_stack(tmp_path, service("parent", "--no-token", "--orphan", "60",
                                         extra='ready = "started"'))
    orphans: list[int] = []
    try:
        with supervised(path) as (sup, lines, result):
            wait_for(lambda: any("orphan pid" in ln for ln in lines.of("parent")), 15,
                     "the orphan")
            orphans = [int(m) for ln in lines.of("parent")
                       for m in re.findall(r"orphan pid (\d+)", ln)]
            t0 = time.monotonic()
            sup.request_stop("enough")
            assert finish(result, 10) == 0
            assert time.monotonic() - t0 < 8
        assert only(sup, "launcher", "stopped").detail["stuck"] == []
    finally:
        for pid in orphans:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_tokens_declared_before_the_launcher_started_are_seen(tmp_path):
    """A service started elsewhere (another host of the stack) may have declared its token
    before this launcher joined: the launcher asks for the tokens that already exist."""
    port = zenoh_config.free_port()
    other = zenoh.open(zenoh_config.peer_config(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        token = other.liveliness().declare_token(keys.liveliness_key("uav9", "elsewhere"))
        header = HEADER.replace('listen = ["tcp/127.0.0.1:0"]',
                                'listen = ["tcp/127.0.0.1:0"]\n'
                                f'connect = ["tcp/127.0.0.1:{port}"]')
        path = write_stack(tmp_path, service("a", "--no-token", extra='ready = "started"'),
                           header=header)
        with supervised(path) as (sup, lines, result):
            wait_for(lambda: sup.events_of("elsewhere", "token"), 10, "the earlier token")
        assert only(sup, "elsewhere", "token").detail == {
            "key": "activeteleop/v1/uav9/elsewhere/alive"}
        token.undeclare()
    finally:
        other.close()


def test_tokens_of_an_earlier_instance_neither_make_a_new_one_ready_nor_hide_it(tmp_path):
    """An earlier instance's tokens (with its nonce, or plain and put before this start) do
    not count for a new start, and losing them later changes nothing for the new one."""
    port = zenoh_config.free_port()
    other = zenoh.open(zenoh_config.peer_config(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        stale = [other.liveliness().declare_token(keys.liveliness_key("uav9", "a", "0ld0ld00")),
                 other.liveliness().declare_token(keys.liveliness_key("uav9", "a"))]
        header = HEADER.replace('listen = ["tcp/127.0.0.1:0"]',
                                'listen = ["tcp/127.0.0.1:0"]\n'
                                f'connect = ["tcp/127.0.0.1:{port}"]')
        path = write_stack(tmp_path, service("a", "--delay", "1.5"), header=header)
        with supervised(path) as (sup, lines, result):
            wait_for(lambda: len(sup.events_of("a", "token")) >= 2, 10, "the stale tokens")
            assert not sup.events_of("a", "ready")
            for token in stale:
                token.undeclare()
            wait_for(lambda: sup.events_of("a", "ready"), 10, "a ready")
            start, ready = only(sup, "a", "start"), only(sup, "a", "ready")
            assert ready.t - start.t >= 1.4
            assert ready.detail["how"] == \
                f"token activeteleop/v1/uav9/a/alive/{start.detail['instance']} seen"
            assert {e.detail["key"] for e in sup.events_of("a", "token-lost")} == {
                "activeteleop/v1/uav9/a/alive/0ld0ld00", "activeteleop/v1/uav9/a/alive"}
    finally:
        other.close()


class _FakeSample:
    def __init__(self, key: str, kind) -> None:
        self.key_expr, self.kind = key, kind


def test_a_late_loss_of_the_old_instances_token_leaves_the_new_ones(tmp_path):
    """The order a restart can produce on the bus: the new instance's token arrives, then the
    loss of the old one's. The new token stays and makes its start ready."""
    sup = Supervisor(load_stack(write_stack(tmp_path, service("a"))), echo=lambda line: None)
    s = sup._services["a"]
    s.instance, s.started_at = "00000002", time.monotonic()
    sup._on_token(_FakeSample(keys.liveliness_key("uav9", "a", "00000002"),
                              zenoh.SampleKind.PUT))
    sup._on_token(_FakeSample(keys.liveliness_key("uav9", "a", "00000001"),
                              zenoh.SampleKind.DELETE))
    assert sup._token_of(s, dict(sup._tokens)) == "activeteleop/v1/uav9/a/alive/00000002"
    sup._on_token(_FakeSample(keys.liveliness_key("uav9", "a", "00000002"),
                              zenoh.SampleKind.DELETE))
    assert sup._token_of(s, dict(sup._tokens)) is None
    sup._on_token(_FakeSample(keys.liveliness_key("uav9", "a"), zenoh.SampleKind.PUT))
    assert sup._token_of(s, dict(sup._tokens)) == "activeteleop/v1/uav9/a/alive"
    s.started_at = time.monotonic() + 1.0  # a plain token put before this start
    assert sup._token_of(s, dict(sup._tokens)) is None
    sup._on_token(_FakeSample("activeteleop/v1/uav9/a/force", zenoh.SampleKind.PUT))
    assert set(sup._tokens) == {("uav9", "a", None)}


def test_a_service_that_ignores_the_nonce_is_ready_by_its_plain_token(tmp_path):
    path = write_stack(tmp_path, service("a", "--plain-token", "--delay", "0.3"))
    with supervised(path) as (sup, lines, result):
        wait_for(lambda: sup.events_of("a", "ready"), 10, "a ready")
    assert only(sup, "a", "ready").detail["how"] == "token activeteleop/v1/uav9/a/alive seen"


def test_a_launcher_killed_with_sigkill_takes_its_stack_with_it(tmp_path):
    """Its watchdog sees the pipe close: SIGTERM to every group, SIGKILL after sigterm_s to the
    stubborn one (and its grandchild); a service that had already exited is not signalled."""
    header = HEADER.replace("sigterm_s = 2.0", "sigterm_s = 0.5")
    path = write_stack(tmp_path, service("a", "--spawn"), service("stubborn", "--stubborn"),
                       service("brief", "--no-token", "--exit", "0", extra='ready = "started"'),
                       header=header)
    out = tmp_path / "out"
    with launcher_process(path, out) as launcher:
        wait_for(lambda: has_event(out, "stubborn", "ready") and has_event(out, "a", "ready")
                 and has_event(out, "brief", "exit"), 15, "the stack to be ready")
        time.sleep(0.3)  # the launcher tells the watchdog that brief's group has emptied
        t_kill = time.monotonic()
        launcher.kill()
        launcher.wait(timeout=5)
        timeline = read_events(out)
        pids = [e["detail"]["pid"] for e in timeline if e["kind"] == "start"]
        log = (out / "launcher.log").read_text()
        pids += [int(m) for m in re.findall(r"grandchild pid (\d+)", log)]
        assert len(pids) == 5
        try:
            wait_for(lambda: not any(pid_alive(p) for p in pids), 10, "the stack to stop")
            print(f"\nkill -9 of the launcher: its stack was gone after "
                  f"{time.monotonic() - t_kill:.2f} s (sigterm_s = 0.5 s, polled every 20 ms)")
        finally:
            assert_all_dead(pids)
    groups = {e["service"]: e["detail"]["pid"] for e in timeline if e["kind"] == "start"}
    wait_for(lambda: "watchdog:" in (out / "launcher.log").read_text(), 5, "the watchdog's line")
    said = (out / "launcher.log").read_text().splitlines()[-1]
    assert said == (f"watchdog: the launcher is gone; SIGTERM to process groups "
                    f"[{groups['a']}, {groups['stubborn']}], SIGKILL to [{groups['stubborn']}]")
    (dog,) = [e["detail"]["pid"] for e in timeline if e["kind"] == "watchdog"]
    wait_for(lambda: not pid_alive(dog), 5, "the watchdog to exit")


def test_the_watchdog_leaves_when_the_launcher_stops_its_stack(tmp_path):
    path = write_stack(tmp_path, service("a", "--no-token", "--exit", "0",
                                         extra='ready = "started"'))
    sup = Supervisor(load_stack(path), echo=Lines(), out_dir=tmp_path / "out")
    assert sup.run(10.0) == 0
    (dog,) = [e.detail["pid"] for e in sup.events_of("launcher", "watchdog")]
    assert not pid_alive(dog)
    assert "watchdog:" not in (tmp_path / "out" / "launcher.log").read_text()


def test_the_watchdog_forgets_the_group_of_an_exited_leader_and_keeps_the_others(tmp_path,
                                                                                   monkeypatch):
    """A group is forgotten (told ``-pgid``) once its leader is not running and it has emptied;
    a group whose leader runs, or that still has members, is kept; without /proc the check
    falls back to signal 0 per group."""
    sup = Supervisor(load_stack(write_stack(tmp_path, service("a"), service("b"))),
                     echo=lambda line: None)
    told: list[str] = []
    monkeypatch.setattr(sup, "_tell_watchdog", told.append)
    a, b = sup._services["a"], sup._services["b"]
    exited = subprocess.Popen([sys.executable, "-c", "pass"], start_new_session=True)
    exited.wait()
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"],
                               start_new_session=True)
    try:
        a.proc, a.exit_recorded = exited, True
        b.proc, b.exit_recorded = running, False
        sup._watched = {exited.pid, running.pid}
        sup._forget_empty_groups()
        assert told == [f"-{exited.pid}"] and sup._watched == {running.pid}
        monkeypatch.setattr(supervisor_module, "live_groups", lambda: None)
        b.exit_recorded = True  # its leader is not the launcher's to run any more, but alive
        sup._forget_empty_groups()
        assert told == [f"-{exited.pid}"] and sup._watched == {running.pid}
        running.kill()
        running.wait()
        sup._forget_empty_groups()
        assert told == [f"-{exited.pid}", f"-{running.pid}"] and sup._watched == set()
    finally:
        running.kill()
        running.wait()


def test_a_started_service_is_watched_by_its_group(tmp_path):
    sup = Supervisor(load_stack(write_stack(tmp_path, service("a", "--no-token"))),
                     echo=lambda line: None)
    told: list[str] = []
    sup._tell_watchdog = told.append
    a = sup._services["a"]
    sup._start(a)
    try:
        assert sup._watched == {a.proc.pid} and told == [f"+{a.proc.pid}"]
    finally:
        os.killpg(a.proc.pid, signal.SIGKILL)
        a.proc.wait()


FLEET_HEADER = HEADER.replace('vehicle = "uav9"', 'vehicle = "uav1"')


def fleet_stack(tmp_path: Path) -> Path:
    """uav-sim on the stack's vehicle, its twin uav-sim-2 on uav2 (the same process service),
    a vision on uav2 that waits for it."""
    return write_stack(
        tmp_path,
        service("uav-sim", "--say-vehicle"),
        service("uav-sim-2", "--say-vehicle", "--token-service", "uav-sim",
                extra='vehicle = "uav2"\nservice = "uav-sim"\nenv = { WHO = "{vehicle}" }'),
        service("vision", "--say-vehicle", extra='vehicle = "uav2"\n'
                                                 'depends_on = ["uav-sim-2"]'),
        header=FLEET_HEADER)


def test_each_service_gets_its_own_vehicle_and_is_awaited_by_its_own_token(tmp_path,
                                                                            monkeypatch):
    """Unit level, no process: the environment, the token keys and which tokens make whom
    ready, every vehicle's tokens in the bookkeeping, and the run-state record."""
    sup = Supervisor(load_stack(fleet_stack(tmp_path)), echo=lambda line: None)
    sim, sim2, vision = (sup._services[n] for n in ("uav-sim", "uav-sim-2", "vision"))
    env1, env2 = sup._env(sim.spec, "00000001"), sup._env(sim2.spec, "00000002")
    assert (env1[zenoh_config.ENV_VEHICLE], env2[zenoh_config.ENV_VEHICLE]) == ("uav1", "uav2")
    assert env2[zenoh_config.ENV_SERVICE] == "uav-sim-2" and env2["WHO"] == "uav2"
    assert sup._env(vision.spec, "")[zenoh_config.ENV_VEHICLE] == "uav2"
    assert sup.stack.vehicles == ("uav1", "uav2")
    assert sim2.spec.liveliness_key("00000002") == "activeteleop/v1/uav2/uav-sim/alive/00000002"
    assert vision.spec.liveliness_key() == "activeteleop/v1/uav2/vision/alive"
    now = time.monotonic()
    for s, instance in ((sim, "00000001"), (sim2, "00000002"), (vision, "00000003")):
        s.instance, s.started_at = instance, now
    # uav2's token of the process service uav-sim with uav-sim-2's nonce: uav-sim-2's, not
    # uav-sim's (uav1), whatever the nonce
    sup._on_token(_FakeSample(keys.liveliness_key("uav2", "uav-sim", "00000002"),
                              zenoh.SampleKind.PUT))
    sup._on_token(_FakeSample(keys.liveliness_key("uav2", "uav-sim", "00000001"),
                              zenoh.SampleKind.PUT))
    tokens = dict(sup._tokens)
    assert sup._token_of(sim2, tokens) == "activeteleop/v1/uav2/uav-sim/alive/00000002"
    assert sup._token_of(sim, tokens) is None
    assert sup._token_of(vision, tokens) is None
    sup._on_token(_FakeSample(keys.liveliness_key("uav1", "uav-sim"), zenoh.SampleKind.PUT))
    sup._on_token(_FakeSample(keys.liveliness_key("uav2", "vision"), zenoh.SampleKind.PUT))
    tokens = dict(sup._tokens)
    assert sup._token_of(sim, tokens) == "activeteleop/v1/uav1/uav-sim/alive"
    assert sup._token_of(vision, tokens) == "activeteleop/v1/uav2/vision/alive"
    # the events of a token are its service's; a foreign token on another vehicle or of a
    # name of the stack says its vehicle
    sup._on_token(_FakeSample(keys.liveliness_key("uav2", "estimator"), zenoh.SampleKind.PUT))
    sup._on_token(_FakeSample(keys.liveliness_key("uav1", "vision"), zenoh.SampleKind.PUT))
    sup._on_token(_FakeSample(keys.liveliness_key("uav1", "other"), zenoh.SampleKind.PUT))
    sup._on_token(_FakeSample(keys.liveliness_key("uav7", "uav-sim"), zenoh.SampleKind.PUT))
    assert [(e.service, e.detail["key"]) for e in sup.events_of(kind="token")] == [
        ("uav-sim-2", "activeteleop/v1/uav2/uav-sim/alive/00000002"),
        ("uav-sim-2", "activeteleop/v1/uav2/uav-sim/alive/00000001"),
        ("uav-sim", "activeteleop/v1/uav1/uav-sim/alive"),
        ("vision", "activeteleop/v1/uav2/vision/alive"),
        ("uav2/estimator", "activeteleop/v1/uav2/estimator/alive"),
        ("uav1/vision", "activeteleop/v1/uav1/vision/alive"),
        ("other", "activeteleop/v1/uav1/other/alive")]       # uav7 is no vehicle of the stack
    assert ("uav7", "uav-sim", None) not in sup._tokens
    sup._on_token(_FakeSample(keys.liveliness_key("uav2", "uav-sim", "00000002"),
                              zenoh.SampleKind.DELETE))
    assert sup._token_of(sim2, dict(sup._tokens)) is None
    assert only(sup, "uav-sim-2", "token-lost").detail == {
        "key": "activeteleop/v1/uav2/uav-sim/alive/00000002"}
    # the run-state file: the stack's vehicle, and every vehicle of the stack
    monkeypatch.setenv("ACTIVETELEOP_RUN_DIR", str(tmp_path / "run"))
    sup.endpoints = ("tcp/127.0.0.1:7447",)
    sup._announce()
    try:
        record = json.loads(sup._run_file.read_text())
    finally:
        supervisor_module.run_state.remove(sup._run_file)
    assert (record["vehicle"], record["vehicles"]) == ("uav1", ["uav1", "uav2"])


def test_services_of_two_vehicles_on_one_bus(tmp_path):
    """Real processes: uav-sim-2 declares the token of service uav-sim under uav2, which makes
    it ready (the launcher watches uav2's tokens too) and starts vision; a service of uav3 that
    declares no token is said not ready by its own token's key."""
    path = fleet_stack(tmp_path)
    text = path.read_text() + service("mute", "--no-token", extra='vehicle = "uav3"\n'
                                                                   "ready_timeout_s = 0.5")
    path.write_text(text)
    with supervised(path) as (sup, lines, result):
        wait_for(lambda: sup.events_of("vision", "ready") and sup.events_of("mute",
                                                                            "ready-timeout"),
                 15, "vision ready and mute's time-out")
        sup.request_stop("enough")
        assert finish(result, 10) == 0
    start2, ready2 = only(sup, "uav-sim-2", "start"), only(sup, "uav-sim-2", "ready")
    assert start2.detail["vehicle"] == "uav2"
    assert ready2.detail["how"] == (
        f"token activeteleop/v1/uav2/uav-sim/alive/{start2.detail['instance']} seen")
    start1 = only(sup, "uav-sim", "start")
    assert only(sup, "uav-sim", "ready").detail["how"] == (
        f"token activeteleop/v1/uav1/uav-sim/alive/{start1.detail['instance']} seen")
    vision = only(sup, "vision", "start")
    assert vision.t >= ready2.t
    assert only(sup, "vision", "ready").detail["how"] == (
        f"token activeteleop/v1/uav2/vision/alive/{vision.detail['instance']} seen")
    for name, vehicle in (("uav-sim", "uav1"), ("uav-sim-2", "uav2"), ("vision", "uav2")):
        assert f"vehicle {vehicle}" in lines.of(name), name
    said = [re.sub(r"pid \d+", "pid N", ln) for ln in lines.of("launcher")]
    assert said[0].startswith("stack test (vehicles uav1, uav2, uav3): zenoh on ")
    assert {"started uav-sim: pid N", "started uav-sim-2 of uav2: pid N",
            "started vision of uav2: pid N", "started mute of uav3: pid N"} <= set(said)
    instance = only(sup, "mute", "start").detail["instance"]
    assert (f"mute not ready after 0.5 s: token activeteleop/v1/uav3/mute/alive/{instance} "
            "not seen") in said
    assert sup.states == {"uav-sim": "exited", "uav-sim-2": "exited", "vision": "exited",
                          "mute": "exited"}
