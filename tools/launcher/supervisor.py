"""Process supervision: start a stack's services in dependency order, watch them, stop them.

- Each service is one child process in its own session and process group (``setsid``), with
  stdin from /dev/null and stdout+stderr on one pipe; a thread per child copies its lines to the
  launcher's output prefixed ``[service]`` (and, with an output folder, to ``logs/<service>.log``).
- A service starts once every service it depends on is **ready**: its liveliness token
  ``keys.liveliness_key(vehicle, service, instance)`` has been seen on Zenoh (the service's own
  vehicle and service fields of the stack file: by default the stack's vehicle and the service's
  name), ``instance`` being the nonce this start got in ``ACTIVETELEOP_INSTANCE`` (a plain
  ``.../alive`` token counts if it was put since the start), or, with ``ready = "started"``, its
  process runs. A dependency not ready within its ``ready_timeout_s`` while someone waits for it
  stops the stack. The launcher watches the tokens of every vehicle of the stack.
- An exit with code 0 is final. A failure (non-zero code or a signal the launcher did not send)
  of an ``on-failure`` service schedules a restart after an exponential backoff; after
  ``max_restarts`` consecutive restarts the launcher gives up and stops the stack, as it does at
  the first failure of a ``never`` service. When the last service has exited with code 0, the
  stack is done. When a service's main process exits, what is left of its process group is
  killed (SIGKILL) before anything else happens.
- Shutdown (duration elapsed, SIGINT/SIGTERM to the launcher, a fatal failure) sends SIGINT to
  every child's process group, then SIGTERM to the groups still alive after ``sigint_s``, then
  SIGKILL after ``sigterm_s``, waiting at most ``sigkill_s`` more; children are always reaped.
  A second SIGINT/SIGTERM to the launcher skips to the next stage.
- A watchdog process (:mod:`activeteleop.tools.launcher.watchdog`, in a session of its own) learns
  every service's process group over a pipe that only the launcher holds: if the launcher dies
  without stopping its stack (SIGKILL, a crash), the pipe closes and the watchdog stops the
  groups (SIGTERM, then SIGKILL after ``sigterm_s``).

`events` is the timeline of what happened (for tests and for ``events.jsonl`` in the output
folder): kinds ``start``, ``spawn-error``, ``token``, ``token-lost``, ``ready``, ``ready-timeout``,
``exit``, ``restart-scheduled``, ``gave-up``, ``leftovers-killed``, ``stop``, ``signal``,
``watchdog``, ``watchdog-lost``, ``stopped`` (whose detail holds every service's final state).
The events of a token are the stack service's whose token it is; those of a token of no service
of the stack are its ``<service>``'s when that names no service of the stack and its vehicle is
the stack's, ``<vehicle>/<service>``'s otherwise.
`states` says where each service is: ``waiting``, ``running``, ``backoff``, ``exited`` (code 0,
or stopped by the launcher), ``failed`` (a failure, or a code other than 0 when stopped),
``not started``.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import zenoh

from activeteleop.protocol import keys
from activeteleop.services.runtime import (
    clock_sync,
    host_router,
    producers,
    run_state,
    zenoh_config,
)
from activeteleop.tools.launcher.stack import (
    RouterSpec,
    ServiceSpec,
    Stack,
    StackError,
    load_stack,
)

LAUNCHER = "launcher"
EXIT_OK = 0
EXIT_FAILED = 1


ENV_LINK_LISTEN = "ACTIVETELEOP_LINK_LISTEN"
ENV_LINK_CONNECT = "ACTIVETELEOP_LINK_CONNECT"


@dataclass(frozen=True)
class Event:
    t: float  # seconds since the supervisor started, to 0.1 ms
    service: str  # "launcher" for the launcher's own events
    kind: str
    detail: dict[str, Any] = field(default_factory=dict)


# ---- processes --------------------------------------------------------------------------------
def _proc_table() -> list[tuple[int, str, int, int]] | None:
    """(pid, state, ppid, pgrp) of every process, from /proc; None without /proc."""
    try:
        names = os.listdir("/proc")
    except OSError:
        return None
    rows = []
    for name in names:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as f:
                stat = f.read().decode("ascii", "replace")
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) >= 3:
            rows.append((int(name), fields[0], int(fields[1]), int(fields[2])))
    return rows


def live_groups() -> set[int] | None:
    """The process groups that have a member that is not a zombie; None without /proc."""
    table = _proc_table()
    if table is None:
        return None
    return {pgrp for _, state, _, pgrp in table if state not in "ZX"}


def _answers_signals(pgid: int) -> bool:
    """Whether signal 0 reaches the group (zombies included: the check without /proc)."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def group_alive(pgid: int) -> bool:
    """Whether the process group has a member that is not a zombie."""
    live = live_groups()
    return _answers_signals(pgid) if live is None else pgid in live


def signal_group(pgid: int, sig: signal.Signals) -> None:
    """Send sig to a process group that may be gone already (or no longer ours)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


PR_SET_CHILD_SUBREAPER = 36   # linux/prctl.h


def become_subreaper() -> bool:
    """Linux: orphaned descendants are re-parented to this process (which then reaps them)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None).prctl(PR_SET_CHILD_SUBREAPER, 1) == 0
    except (OSError, AttributeError):
        return False


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


#: What a run writes into its output folder besides what its services write.
RUN_FILES = ("launcher.log", "events.jsonl", "logs")


def set_aside_previous_run(out_dir: Path) -> Path | None:
    """Move an earlier run's launcher files (RUN_FILES) in `out_dir` to ``run-<n>/`` (the first
    free n), so that a new run into the same folder truncates nothing; returns that folder."""
    present = [out_dir / name for name in RUN_FILES if (out_dir / name).exists()]
    if not present:
        return None
    n = 1
    while (out_dir / f"run-{n}").exists():
        n += 1
    kept = out_dir / f"run-{n}"
    kept.mkdir()
    for path in present:
        path.rename(kept / path.name)
    return kept


def run_pki(folder: Path) -> Path:
    """A CA and the certificate of every process of this run (role local, for 127.0.0.1) in
    folder (0700; the keys 0600): the run's bus is mutual TLS with them (zenoh_config)."""
    from activeteleop.tools.hosts import pki

    folder.mkdir(mode=0o700)
    pki.init(folder, days=30)
    pki.issue(folder, zenoh_config.LOCAL_ROLE, ips=[zenoh_config.LOOPBACK], days=30)
    (folder / "ca.key").unlink()         # nothing more is issued: the CA's key is not kept
    return folder


def resolved_router(spec: RouterSpec, environ: dict[str, str] | os._Environ
                    ) -> host_router.HostRouter:
    """The stack's router with the environment's overrides (ACTIVETELEOP_PKI,
    ACTIVETELEOP_LINK_LISTEN, ACTIVETELEOP_LINK_CONNECT) and a free local port for 0."""
    pki = Path(environ.get(zenoh_config.ENV_PKI) or spec.pki)
    listen = zenoh_config.split_endpoints(environ.get(ENV_LINK_LISTEN)) or spec.link_listen
    connect = zenoh_config.split_endpoints(environ.get(ENV_LINK_CONNECT)) or spec.link_connect
    port = spec.local_port or zenoh_config.free_port()
    router = host_router.HostRouter(spec.role, pki, port, tuple(listen), tuple(connect),
                                    spec.acl)
    router.check_files()
    return router


class _Service:
    """The supervisor's state of one service."""

    def __init__(self, spec: ServiceSpec) -> None:
        self.spec = spec
        self.state = "waiting"  # waiting | running | backoff | exited | failed | not started
        self.proc: subprocess.Popen[bytes] | None = None
        self.started_at = 0.0
        self.ready = False
        self.ever_ready = False
        self.timeout_reported = False
        self.exit_recorded = True
        self.returncode: int | None = None
        self.consecutive = 0
        self.restarts = 0
        self.next_start = 0.0
        self.pids: list[int] = []
        self.readers: list[threading.Thread] = []
        self.instance = ""  # the nonce of the current start (its token's last key chunk)

    def running(self) -> bool:
        return self.proc is not None and not self.exit_recorded


class Supervisor:
    """Runs one stack until its duration elapses, a stop is requested or a service fails.

    `echo` receives every output line (default: printed to stdout). `out_dir`, if given, receives
    ``launcher.log`` (everything echoed), ``events.jsonl`` and ``logs/<service>.log`` (restarts
    append); a run into a folder that holds an earlier run's moves those to ``run-<n>/`` first
    (set_aside_previous_run): nothing is truncated, and nothing is written outside the folder.
    """

    def __init__(self, stack: Stack, out_dir: Path | None = None,
                 echo: Callable[[str], None] | None = None, subreaper: bool = False,
                 poll_s: float = 0.02) -> None:
        self.stack = stack
        self.out_dir = None if out_dir is None else Path(out_dir).resolve()
        if self.out_dir is None and stack.uses_out():
            raise StackError([f"{stack.path}: a service uses {{out}}, which needs an output "
                              "folder (--out DIR)"])
        self._echo = echo or self._print
        self._subreaper = become_subreaper() if subreaper else False
        self.poll_s = poll_s
        self._services = {name: _Service(stack.services[name]) for name in stack.order}
        self._width = max(len(n) for n in [*self._services, LAUNCHER]) + 2
        self._lock = threading.Lock()
        self._events: list[Event] = []
        #: (vehicle, service, instance or None) -> when its live token was put
        self._tokens: dict[tuple[str, str, str | None], float] = {}
        #: (vehicle, service) of a token -> the stack's service whose token it is
        self._token_owner = {(spec.vehicle, spec.service): name
                             for name, spec in stack.services.items()}
        self._stop = threading.Event()
        self._hurry = threading.Event()
        self._signals: list[int] = []  # appended by signal handlers (no locks there)
        self._stop_reason: str | None = None
        self._exit_code = EXIT_OK
        self._t0 = time.monotonic()
        self._session: zenoh.Session | None = None
        self._liveliness_subs: list[Any] = []
        self.endpoints: tuple[str, ...] = ()  # where the launcher listens (ports resolved)
        self.router: host_router.HostRouter | None = None
        #: the run's private folder (runtime/run_state.py): the sockets of its default bus and
        #: the state its services resume from (ACTIVETELEOP_STATE_DIR)
        self.bus_dir: Path | None = None
        #: the run's own certificates of its default (mutual-TLS) bus, None on another bus
        self.tls: Path | None = None
        self._run_file: Path | None = None
        self._launcher_log: IO[str] | None = None
        self._events_log: IO[str] | None = None
        self._orphans_checked = 0.0
        self._watchdog: subprocess.Popen[bytes] | None = None
        self._watched: set[int] = set()  # process groups the watchdog knows
        for spec in stack.services.values():  # expand once now: {out} problems show up early
            self._argv(spec)
            self._env(spec, "")
            self._cwd(spec)

    # ---- what tests and callers look at -----------------------------------------------------
    @property
    def events(self) -> list[Event]:
        with self._lock:
            return list(self._events)

    def events_of(self, service: str | None = None, kind: str | None = None) -> list[Event]:
        return [e for e in self.events
                if (service is None or e.service == service) and (kind is None or e.kind == kind)]

    @property
    def states(self) -> dict[str, str]:
        """Each service's state (see the module's docstring)."""
        return {name: s.state for name, s in self._services.items()}

    @property
    def restart_counts(self) -> dict[str, int]:
        return {name: s.restarts for name, s in self._services.items()}

    @property
    def pids(self) -> dict[str, list[int]]:
        """Every pid each service has had, in order."""
        return {name: list(s.pids) for name, s in self._services.items()}

    def monotonic_of(self, event: Event) -> float:
        """The time.monotonic() of an event (its t counts from the run's start)."""
        return self._t0 + event.t

    @property
    def stop_reason(self) -> str | None:
        return self._stop_reason

    def request_stop(self, reason: str = "stop requested", code: int = EXIT_OK) -> None:
        """Begin the shutdown (thread-safe; the first reason and code win)."""
        with self._lock:
            if self._stop_reason is not None:
                return
            self._stop_reason = reason
            self._exit_code = code
        self._event(LAUNCHER, "stop", reason=reason, code=code)
        self._say(f"stopping: {reason}")
        self._stop.set()

    def hurry(self) -> None:
        """During the shutdown: skip to the next escalation stage."""
        self._hurry.set()

    def signal_received(self, signum: int) -> None:
        """For a signal handler: the first signal stops the stack, the next ones hurry it.

        Only appends to a list, so it is safe whatever the interrupted thread was holding.
        """
        self._signals.append(signum)

    def _check_signals(self) -> None:
        if self._signals and self._stop_reason is None:
            signum = self._signals[0]
            self.request_stop(f"received {_signal_name(signum)}", 128 + signum)

    # ---- output -----------------------------------------------------------------------------
    @staticmethod
    def _print(line: str) -> None:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()

    def _line(self, who: str, text: str) -> None:
        line = f"[{who}]".ljust(self._width) + " " + text
        with self._lock:
            with contextlib.suppress(OSError, ValueError):  # a closed or broken stdout
                self._echo(line)
            if self._launcher_log is not None:
                self._launcher_log.write(line + "\n")
                self._launcher_log.flush()

    def _say(self, text: str) -> None:
        self._line(LAUNCHER, text)

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _event(self, service: str, kind: str, **detail: Any) -> None:
        event = Event(round(self._now(), 4), service, kind, detail)
        with self._lock:
            self._events.append(event)
            if self._events_log is not None:
                self._events_log.write(json.dumps(event.__dict__) + "\n")
                self._events_log.flush()

    def _pump(self, name: str, stream: IO[bytes], log: IO[str] | None) -> None:
        try:
            for raw in iter(lambda: stream.readline(65536), b""):
                text = raw.decode("utf-8", "replace").rstrip("\r\n")
                self._line(name, text)
                if log is not None:
                    log.write(text + "\n")
                    log.flush()
        except (OSError, ValueError):
            pass
        finally:
            stream.close()
            if log is not None:
                log.close()

    # ---- zenoh ------------------------------------------------------------------------------
    def _open_zenoh(self) -> None:
        z = self.stack.zenoh
        self.bus_dir = run_state.bus_dir(self.stack.name, os.getpid())
        if z.router is not None:
            self.router = resolved_router(z.router, os.environ)
            self.endpoints = (self.router.local_endpoint,)
            config = host_router.config(self.router.settings())
        else:
            if z.listen:
                self.endpoints = tuple(zenoh_config.resolve_endpoint(e) for e in z.listen)
            elif z.bus == "unix":
                self.endpoints = (zenoh_config.unix_endpoint(self.bus_dir / "launcher.sock"),)
            else:
                self.tls = run_pki(self.bus_dir / "pki")
                self.endpoints = tuple(zenoh_config.resolve_endpoint(e)
                                       for e in zenoh_config.TLS_LISTEN)
            config = zenoh_config.peer_config(listen=self.endpoints, connect=z.connect,
                                              base_file=z.config, tls=self.tls)
        self._session = zenoh.open(config)
        if self.router is not None:
            self._clock = clock_sync.serve(self._session, self.router.role)
        self._liveliness_subs = [
            self._session.liveliness().declare_subscriber(
                keys.all_liveliness(vehicle), self._on_token, history=True)
            for vehicle in self.stack.vehicles]
        self._liveliness_subs += [
            self._session.liveliness().declare_subscriber(keys.all_claims(vehicle),
                                                          self._on_claim)
            for vehicle in self.stack.vehicles]

    def _token_name(self, vehicle: str, service: str) -> str:
        """Who the events of a token are of (the module's docstring)."""
        owner = self._token_owner.get((vehicle, service))
        if owner is not None:
            return owner
        if vehicle == self.stack.vehicle and service not in self._services:
            return service
        return f"{vehicle}/{service}"

    def _on_token(self, sample: zenoh.Sample) -> None:
        try:
            vehicle, service, instance = keys.parse_liveliness(str(sample.key_expr))
        except ValueError:
            return
        if vehicle not in self.stack.vehicles:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if alive:
                self._tokens[(vehicle, service, instance)] = time.monotonic()
            else:
                self._tokens.pop((vehicle, service, instance), None)
        self._event(self._token_name(vehicle, service), "token" if alive else "token-lost",
                    key=str(sample.key_expr))

    def _on_claim(self, sample: zenoh.Sample) -> None:
        """A producer's claim of a key of the stack's vehicles (services/runtime/producers.py)
        by a process that is none of this stack's services: logged (it refuses itself when one
        of ours holds the key)."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            claim = producers.Claim.parse(str(sample.key_expr))
        except ValueError:
            return
        ours = {s.instance for s in self._services.values() if s.instance}
        if claim.instance in ours:
            return
        vehicle, service, topic = keys.parse(claim.key)
        self._event(LAUNCHER, "foreign-producer", key=claim.key, producer=claim.service,
                    instance=claim.instance, host=claim.host, stack=claim.stack)
        self._say(f"a producer from outside this stack claimed {vehicle}/{service}/{topic}: "
                  f"{claim.describe()} (one source per vehicle: it refuses to run beside "
                  "this stack's)")

    def _close_zenoh(self) -> None:
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()
            self._session = None

    def _announce(self) -> None:
        """The run-state file that tools started by hand find (runtime/run_state.py)."""
        record = {"stack": self.stack.name, "vehicle": self.stack.vehicle,
                  "vehicles": list(self.stack.vehicles), "pid": os.getpid(),
                  "endpoints": self.connect_endpoints(), "started": time.time(), "router": None,
                  "bus_dir": None if self.bus_dir is None else str(self.bus_dir),
                  "tls": None if self.tls is None else str(self.tls)}
        if self.router is not None:
            record["router"] = {"endpoint": self.router.local_endpoint,
                                "role": self.router.role, "pki": str(self.router.pki)}
        try:
            self._run_file = run_state.write(run_state.run_dir(), record)
        except OSError as exc:  # a read-only run folder: tools then need the environment
            self._say(f"cannot write the run-state file: {exc}")

    def join_env(self) -> dict[str, str]:
        """The environment of a process started beside the stack that joins its bus (the
        launcher's endpoints and, on the run's TLS bus, its certificates)."""
        env = {zenoh_config.ENV_CONNECT: ",".join(self.connect_endpoints())}
        if self.tls is not None:
            env[zenoh_config.ENV_TLS] = str(self.tls)
        if self.stack.zenoh.config is not None:
            env[zenoh_config.ENV_CONFIG] = str(self.stack.zenoh.config)
        return env

    def session_config(self, name: str = "peer") -> zenoh.Config:
        """The Zenoh configuration of a session of this process that joins the stack's bus."""
        return zenoh_config.config_from_env(self.join_env(), name=name)

    def connect_endpoints(self) -> list[str]:
        """What a service connects to: the launcher's endpoints (wildcard hosts made loopback)."""
        shown = []
        for endpoint in self.endpoints:
            if zenoh_config.is_unix(endpoint):
                shown.append(endpoint)
                continue
            proto, host, port = zenoh_config.endpoint_host_port(endpoint)
            if host == "0.0.0.0":
                host = zenoh_config.LOOPBACK
            elif host == "::":
                host = "::1"
            shown.append(f"{proto}/{'[' + host + ']' if ':' in host else host}:{port}")
        return list(dict.fromkeys([*shown, *self.stack.zenoh.connect]))

    # ---- starting ---------------------------------------------------------------------------
    def _argv(self, spec: ServiceSpec) -> list[str]:
        return [self.stack.expand(spec, part, self.out_dir) for part in spec.command]

    def _env(self, spec: ServiceSpec, instance: str) -> dict[str, str]:
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        z = self.stack.zenoh
        env[zenoh_config.ENV_VEHICLE] = spec.vehicle
        env[zenoh_config.ENV_SERVICE] = spec.name
        env[zenoh_config.ENV_INSTANCE] = instance
        env[zenoh_config.ENV_STACK] = self.stack.name
        if self.bus_dir is not None:
            env[zenoh_config.ENV_STATE_DIR] = str(self.bus_dir)
        env[zenoh_config.ENV_CONNECT] = ",".join(self.connect_endpoints())
        env[zenoh_config.ENV_LISTEN] = ",".join(self._service_listen(spec, instance))
        if self.tls is not None:
            env[zenoh_config.ENV_TLS] = str(self.tls)
        else:
            env.pop(zenoh_config.ENV_TLS, None)
        if self.router is not None:
            env[zenoh_config.ENV_ROUTER] = self.router.local_endpoint
            env[zenoh_config.ENV_ROLE] = self.router.role
            env[zenoh_config.ENV_PKI] = str(self.router.pki)
        else:
            for name in (zenoh_config.ENV_ROUTER, zenoh_config.ENV_ROLE, zenoh_config.ENV_PKI):
                env.pop(name, None)
        if z.config is not None:
            env[zenoh_config.ENV_CONFIG] = str(z.config)
        else:
            env.pop(zenoh_config.ENV_CONFIG, None)
        if self.out_dir is not None:
            env[zenoh_config.ENV_OUT] = str(self.out_dir)
        else:
            env.pop(zenoh_config.ENV_OUT, None)
        for table in (self.stack.env, spec.env):
            for name, value in table.items():
                env[name] = self.stack.expand(spec, value, self.out_dir)
        return env

    def _service_listen(self, spec: ServiceSpec, instance: str) -> tuple[str, ...]:
        """A service's own endpoints: the stack file's, a free loopback port of the run's TLS
        bus, or on the Unix bus a socket of its own in the run's folder (one per start: a
        killed instance's file is never in the way)."""
        if self.stack.zenoh.service_listen or self.stack.zenoh.listen:
            return self.stack.zenoh.service_listen or zenoh_config.LOOPBACK_LISTEN
        if self.stack.zenoh.bus != "unix":
            return zenoh_config.TLS_LISTEN
        folder = self.bus_dir or Path("/nonexistent")   # before the run: for the checks only
        return (zenoh_config.unix_endpoint(folder / f"{spec.name}-{instance or 'x'}.sock"),)

    def _cwd(self, spec: ServiceSpec) -> Path | None:
        if spec.cwd is None:
            return None
        # an absolute cwd replaces stack_dir (pathlib's join)
        return self.stack.stack_dir / self.stack.expand(spec, spec.cwd, self.out_dir)

    def _start(self, s: _Service) -> None:
        spec = s.spec
        argv = self._argv(spec)
        log = None
        if self.out_dir is not None:
            log = open(self.out_dir / "logs" / f"{spec.name}.log", "a", encoding="utf-8")  # noqa: SIM115
        replaced, s.instance = s.instance, secrets.token_hex(4)
        env = self._env(spec, s.instance)
        if replaced:
            env[zenoh_config.ENV_REPLACES] = replaced
        try:
            proc = subprocess.Popen(
                argv, env=env, cwd=self._cwd(spec),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
            )
        except OSError as exc:
            if log is not None:
                log.close()
            s.started_at = time.monotonic()
            self._event(spec.name, "spawn-error", argv=argv, error=str(exc))
            self._say(f"cannot start {spec.name}: {exc}")
            s.proc = None
            self._after_exit(s, 127)
            return
        if spec.nice:
            try:
                os.setpriority(os.PRIO_PROCESS, proc.pid, os.getpriority(os.PRIO_PROCESS, 0)
                               + spec.nice)
            except OSError as exc:      # it exited at once; its exit is handled as any other
                self._say(f"cannot lower the priority of {spec.name}: {exc}")
        if log is not None:
            log.write(f"--- pid {proc.pid}: {' '.join(argv)}\n")
            log.flush()
        s.proc = proc
        s.pids.append(proc.pid)
        self._tell_watchdog(f"+{proc.pid}")
        self._watched.add(proc.pid)
        s.state = "running"
        s.started_at = time.monotonic()
        s.ready = s.ever_ready = False
        s.timeout_reported = False
        s.exit_recorded = False
        s.returncode = None
        assert proc.stdout is not None
        reader = threading.Thread(target=self._pump, args=(spec.name, proc.stdout, log),
                                  name=f"launcher-log-{spec.name}", daemon=True)
        reader.start()
        s.readers = [t for t in s.readers if t.is_alive()] + [reader]
        self._event(spec.name, "start", pid=proc.pid, attempt=s.restarts, argv=argv,
                    instance=s.instance, vehicle=spec.vehicle)
        again = f" (restart {s.restarts})" if s.restarts else ""
        self._say(f"started {spec.name}{self._of_vehicle(spec)}{again}: pid {proc.pid}")
        if spec.ready == "started":
            self._mark_ready(s, "process started")

    def _of_vehicle(self, spec: ServiceSpec) -> str:
        """What the launcher's lines add to a service's name: its vehicle, when it is not
        the stack's."""
        return "" if spec.vehicle == self.stack.vehicle else f" of {spec.vehicle}"

    def _mark_ready(self, s: _Service, how: str) -> None:
        s.ready = s.ever_ready = True
        waited = time.monotonic() - s.started_at
        self._event(s.spec.name, "ready", how=how, after_s=round(waited, 4))
        self._say(f"{s.spec.name} is ready ({how} after {waited:.2f} s)")

    # ---- the loop ---------------------------------------------------------------------------
    def _satisfied(self, dep: _Service) -> bool:
        if dep.state == "running":
            return dep.ready
        return dep.state == "exited" and dep.returncode == 0 and dep.ever_ready

    def _token_of(self, s: _Service,
                  tokens: dict[tuple[str, str, str | None], float]) -> str | None:
        """The key of the live token that makes this start of s ready: the one with its instance
        nonce, or a plain one put since it started (a service that ignores the nonce); of the
        service's own vehicle and service."""
        vehicle, service = s.spec.vehicle, s.spec.service
        if (vehicle, service, s.instance) in tokens:
            return s.spec.liveliness_key(s.instance)
        put_at = tokens.get((vehicle, service, None))
        if put_at is not None and put_at >= s.started_at:
            return s.spec.liveliness_key()
        return None

    def _tick(self) -> None:
        now = time.monotonic()
        with self._lock:
            tokens = dict(self._tokens)
        for s in self._services.values():
            if s.running() and s.proc is not None and s.proc.poll() is not None:
                self._record_exit(s)
                if self._stop.is_set():
                    return
            if s.state == "running" and not s.ready:
                token = self._token_of(s, tokens)
                if token is not None:
                    self._mark_ready(s, f"token {token} seen")
                elif now - s.started_at > s.spec.ready_timeout_s and not s.timeout_reported:
                    s.timeout_reported = True
                    self._event(s.spec.name, "ready-timeout", timeout_s=s.spec.ready_timeout_s)
                    self._say(f"{s.spec.name} not ready after {s.spec.ready_timeout_s:g} s: "
                              f"token {s.spec.liveliness_key(s.instance)} "
                              "not seen")
            if s.state == "backoff" and now >= s.next_start:
                s.state = "waiting"
        for s in self._services.values():
            if s.state != "waiting":
                continue
            deps = [self._services[d] for d in s.spec.depends_on]
            for dep in deps:
                if self._satisfied(dep):
                    continue
                if dep.state == "exited":  # a failed one has already stopped the stack
                    self.request_stop(f"{s.spec.name} cannot start: its dependency {dep.spec.name}"
                                      " exited before it was ready", EXIT_FAILED)
                    return
                if dep.state == "running" and dep.timeout_reported:
                    self.request_stop(f"{dep.spec.name} was not ready within "
                                      f"{dep.spec.ready_timeout_s:g} s and {s.spec.name} depends "
                                      "on it", EXIT_FAILED)
                    return
            if all(self._satisfied(dep) for dep in deps):
                self._start(s)
                if self._stop.is_set():
                    return
        if all(s.state == "exited" for s in self._services.values()):
            self.request_stop("every service has exited with code 0")
        self._forget_empty_groups()
        if self._subreaper and now - self._orphans_checked > 1.0:
            self._orphans_checked = now
            self._reap_orphans()

    def _record_exit(self, s: _Service) -> None:
        """Record the exit of s.proc (already reaped), then decide what comes next."""
        assert s.proc is not None
        code = s.proc.returncode
        s.exit_recorded = True
        ran = time.monotonic() - s.started_at
        how = f"signal {_signal_name(-code)}" if code < 0 else f"code {code}"
        self._event(s.spec.name, "exit", pid=s.proc.pid, code=code, ran_s=round(ran, 4))
        # while stopping, the escalation takes care of the rest of the group
        leftovers = not self._stop.is_set() and group_alive(s.proc.pid)
        if leftovers:
            signal_group(s.proc.pid, signal.SIGKILL)
            self._event(s.spec.name, "leftovers-killed", pgid=s.proc.pid)
        self._say(f"{s.spec.name} (pid {s.proc.pid}) exited with {how} after {ran:.2f} s"
                  + ("; killed the rest of its process group" if leftovers else ""))
        self._after_exit(s, code)

    def _after_exit(self, s: _Service, code: int) -> None:
        s.returncode = code
        name = s.spec.name
        if self._stop.is_set():
            s.state = "exited" if code == 0 else "failed"
            return
        if code == 0:
            s.state = "exited"
            return
        if s.spec.restart != "on-failure":
            s.state = "failed"
            self.request_stop(f"{name} failed (exit {code}) and its restart policy is never",
                              EXIT_FAILED)
            return
        if time.monotonic() - s.started_at >= s.spec.backoff.reset_after_s:
            s.consecutive = 0
        if s.consecutive >= s.spec.max_restarts:
            s.state = "failed"
            self._event(name, "gave-up", restarts=s.consecutive)
            self.request_stop(f"{name} failed (exit {code}) after {s.consecutive} restarts "
                              f"(max_restarts = {s.spec.max_restarts})", EXIT_FAILED)
            return
        s.consecutive += 1
        s.restarts += 1
        delay = s.spec.backoff.delay(s.consecutive)
        s.state = "backoff"
        s.next_start = time.monotonic() + delay
        self._event(name, "restart-scheduled", attempt=s.consecutive, delay_s=delay)
        self._say(f"restarting {name} in {delay:.2f} s "
                  f"(restart {s.consecutive}/{s.spec.max_restarts})")

    # ---- the watchdog -----------------------------------------------------------------------
    def _start_watchdog(self) -> None:
        argv = [sys.executable, "-m", "activeteleop.tools.launcher.watchdog",
                "--grace", f"{self.stack.shutdown.sigterm_s:g}"]
        if self.out_dir is not None:
            argv += ["--log", str(self.out_dir / "launcher.log")]
        try:
            self._watchdog = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, start_new_session=True)
        except OSError as exc:
            self._say(f"cannot start the watchdog: {exc}; a killed launcher would leave the "
                      "stack running")
            return
        self._event(LAUNCHER, "watchdog", pid=self._watchdog.pid)

    def _tell_watchdog(self, line: str) -> None:
        dog = self._watchdog
        if dog is None or dog.stdin is None:
            return
        try:
            dog.stdin.write(line.encode() + b"\n")
            dog.stdin.flush()
        except (OSError, ValueError):
            self._say("the watchdog is gone; a killed launcher would leave the stack running")
            self._event(LAUNCHER, "watchdog-lost", code=dog.poll())
            self._watchdog = None

    def _forget_empty_groups(self) -> None:
        """Tell the watchdog the groups that have emptied (their numbers may be reused).

        One read of the process table for all of them; nothing to read while every group's
        leader runs, which is the usual tick."""
        leaders = {s.proc.pid for s in self._services.values() if s.running() and s.proc}
        pending = self._watched - leaders
        if not pending:
            return
        live = live_groups()
        for pgid in sorted(pending):
            if not (_answers_signals(pgid) if live is None else pgid in live):
                self._tell_watchdog(f"-{pgid}")
                self._watched.discard(pgid)

    def _release_watchdog(self) -> None:
        dog = self._watchdog
        if dog is None:
            return
        self._tell_watchdog(".")
        self._watchdog = None
        with contextlib.suppress(OSError, ValueError):
            dog.stdin.close()  # type: ignore[union-attr]
        try:
            dog.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            dog.kill()
            dog.wait()

    # ---- stopping ---------------------------------------------------------------------------
    def _alive(self, s: _Service) -> bool:
        if s.proc is None:
            return False
        return s.proc.poll() is None or group_alive(s.proc.pid)

    def _reap(self) -> None:
        for s in self._services.values():
            if s.running() and s.proc is not None and s.proc.poll() is not None:
                self._record_exit(s)
        if self._subreaper:
            self._reap_orphans()

    def _reap_orphans(self) -> None:
        """Zombies re-parented to us (we are a subreaper) that subprocess does not know."""
        mine = {s.proc.pid for s in self._services.values() if s.proc is not None}
        me = os.getpid()
        for pid, state, ppid, _ in _proc_table() or []:
            if ppid == me and state == "Z" and pid not in mine:
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(pid, os.WNOHANG)

    def _shutdown(self) -> None:
        sd = self.stack.shutdown
        for s in self._services.values():
            if s.state in ("waiting", "backoff"):  # those that ran have failed before
                s.state = "not started" if s.returncode is None else "failed"
        stages = ((signal.SIGINT, sd.sigint_s), (signal.SIGTERM, sd.sigterm_s),
                  (signal.SIGKILL, sd.sigkill_s))
        for sig, wait_s in stages:
            self._reap()
            live = [s for s in self._services.values() if self._alive(s)]
            if not live:
                break
            self._hurry.clear()
            signals_seen = len(self._signals)
            for s in live:
                assert s.proc is not None
                self._event(s.spec.name, "signal", signal=sig.name, pid=s.proc.pid)
                self._say(f"{sig.name} to {s.spec.name} (process group {s.proc.pid})")
                signal_group(s.proc.pid, sig)
            deadline = time.monotonic() + wait_s
            while (time.monotonic() < deadline and not self._hurry.is_set()
                   and len(self._signals) == signals_seen):
                self._reap()
                if not any(self._alive(s) for s in live):
                    break
                time.sleep(0.02)
        for s in self._services.values():
            if s.proc is not None and s.proc.poll() is None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    s.proc.wait(timeout=1.0)
        self._reap()
        stuck = [s.spec.name for s in self._services.values() if self._alive(s)]
        if stuck:
            self._say(f"could not stop: {', '.join(stuck)}")
        for s in self._services.values():
            for reader in s.readers:
                reader.join(timeout=2.0)
        self._event(LAUNCHER, "stopped", code=self._exit_code, stuck=stuck, states=self.states)
        self._say(f"all services stopped ({self._stop_reason}); exit code {self._exit_code}")

    # ---- running ----------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> int:
        """Run the stack; the exit code: 0 (duration, all done, stop requested with code 0),
        1 (a failure), or the code given to `request_stop` (128 + signal for signals)."""
        self._t0 = time.monotonic()
        if self.out_dir is not None:
            kept = set_aside_previous_run(self.out_dir)
            (self.out_dir / "logs").mkdir(parents=True, exist_ok=True)
            self._launcher_log = open(self.out_dir / "launcher.log", "x", encoding="utf-8")  # noqa: SIM115
            self._events_log = open(self.out_dir / "events.jsonl", "x", encoding="utf-8")  # noqa: SIM115
            if kept is not None:
                self._say(f"the previous run's logs in {self.out_dir} moved to {kept}")
        self._start_watchdog()
        try:
            try:
                self._open_zenoh()
            except Exception as exc:  # zenoh raises its own ZError
                self._say(f"cannot open the Zenoh session: {exc}")
                self._stop_reason, self._exit_code = "no Zenoh session", EXIT_FAILED
                return EXIT_FAILED
            order = ", ".join(self.stack.order)
            if self.router is not None:
                r = self.router
                self._say(f"router of the {r.role} host: services on {r.local_endpoint}, link "
                          f"listen {list(r.link_listen)}, connect {list(r.link_connect)}, "
                          f"access control {'on' if r.acl else 'OFF'}")
            vehicles = self.stack.vehicles
            said = (f"vehicle {vehicles[0]}" if len(vehicles) == 1
                    else f"vehicles {', '.join(vehicles)}")
            self._say(f"stack {self.stack.name} ({said}): zenoh on "
                      f"{', '.join(self.endpoints)}; services in order: {order}")
            plain = [e for e in self.endpoints if zenoh_config.is_plaintext_tcp(e)]
            if plain and self.router is None:
                self._say(f"warning: {', '.join(plain)} is plaintext: any user of this host "
                          "can join this bus (leave [zenoh] listen out for the run's own "
                          "mutual-TLS bus; docs/security.md)")
            self._announce()
            if duration_s is not None:
                self._say(f"running for {duration_s:g} s")
            try:
                while not self._stop.is_set():
                    self._check_signals()
                    if self._stop.is_set():
                        break
                    if duration_s is not None and self._now() >= duration_s:
                        self.request_stop(f"duration of {duration_s:g} s elapsed")
                        break
                    self._tick()
                    self._stop.wait(self.poll_s)
            finally:
                if self._stop_reason is None:  # an exception (KeyboardInterrupt) got here
                    self.request_stop("interrupted", EXIT_FAILED)
                self._shutdown()
            return self._exit_code
        finally:
            run_state.remove(self._run_file)
            self._run_file = None
            self._release_watchdog()
            self._close_zenoh()
            run_state.remove_bus_dir(self.bus_dir)
            for f in (self._launcher_log, self._events_log):
                if f is not None:
                    f.close()
            self._launcher_log = self._events_log = None


@contextlib.contextmanager
def _stop_on_signals(sup: Supervisor) -> Iterator[None]:
    """SIGINT/SIGTERM: the first begins the shutdown, the next ones hurry it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        sup.signal_received(signum)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def up(stack_path: Path, duration_s: float | None = None, out_dir: Path | None = None) -> int:
    """`activeteleop up`: run a stack file; the exit code (see Supervisor.run).

    StackError (whose message names the field and line) for a bad stack file; ValueError for a
    duration that is not positive. `duration_s` None: the stack's own ``duration_s``, or until
    SIGINT/SIGTERM.
    """
    stack = load_stack(stack_path)
    if duration_s is None:
        duration_s = stack.duration_s
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"the duration must be positive, got {duration_s}")
    sup = Supervisor(stack, out_dir=out_dir, subreaper=True)
    with _stop_on_signals(sup):
        return sup.run(duration_s)
