"""Stack files: what the launcher starts, parsed and validated.

A stack file is TOML (read with :mod:`tomllib`). Every field is optional unless marked
*required*; a field the launcher does not know is an error, not a silent typo.

.. code-block:: toml

    name = "sim"                # default: the file's stem
    vehicle = "uav1"            # vehicle id in the key expressions (default "uav1"); the
                                # vehicle of every service that does not name its own
    duration_s = 60.0           # stop after this long (default: run until SIGINT/SIGTERM);
                                # `activeteleop up --duration` overrides it
    ready_timeout_s = 15.0      # default readiness timeout of the services (default 15)

    [env]                       # environment of every service (strings or numbers)
    PYTHONUNBUFFERED = "1"

    [zenoh]                     # see activeteleop.services.runtime.zenoh_config
                                # Left out (the default): the run's own bus, mutual TLS on
                                # loopback with a CA made for the run (in a 0700 folder of
                                # the user's run folder); no process without its key joins.
    bus = "tls"                            # or "unix": Unix sockets in that folder
    listen = ["tcp/127.0.0.1:0"]           # the launcher's endpoints instead; port 0 = a free
                                           # port; plaintext tcp: any local user can join
    connect = []                           # extra endpoints for the launcher and every service
    service_listen = ["tcp/127.0.0.1:0"]   # each service's own endpoints (default with listen:
                                           # tcp/127.0.0.1:0; without: a socket of its own)
    # config = "zenoh/peer.json5"          # base Zenoh config file (relative to this file)

    [zenoh.router]              # a host of a multi-host deployment (runtime/host_router.py):
    role = "vehicle"            # required: "ground" or "vehicle", the certificate's name
    pki = "pki"                 # ca.pem, <role>.pem, <role>.key (relative to this file);
                                # the environment's ACTIVETELEOP_PKI overrides it
    local_port = 7448           # the router's loopback TLS port for its services (0: free)
    link_listen = ["tls/0.0.0.0:7447"]      # for the other host's router
    link_connect = []           # the other host's router (ACTIVETELEOP_LINK_LISTEN and
                                # ACTIVETELEOP_LINK_CONNECT override these two)
    acl = true                  # the access control of protocol/access.py
                                # With a router, listen, connect and service_listen are unused:
                                # the launcher's session is the router, the services its
                                # clients.

    [shutdown]                  # escalation, each stage waits this long for the processes
    sigint_s = 5.0
    sigterm_s = 3.0
    sigkill_s = 2.0

    [services.uav-sim]
    command = "{python} -m activeteleop run uav-sim"

    [services.uav-sim-2]        # a second UAV on the same bus
    command = "{python} -m activeteleop run uav-sim"
    vehicle = "uav2"            # this service's vehicle id (default: the stack's vehicle)
    service = "uav-sim"         # the <service> its process puts in its keys, the one of its
                                # liveliness token (default: the name of this table, here
                                # "uav-sim-2"); no two services of a stack may have the same
                                # vehicle and service

    [services.estimator]
    command = ["{python}", "-m", "activeteleop", "run", "estimator"]   # required; list of
                                # strings, or one string split like a shell (shlex)
    args = ["--config", "{stack_dir}/estimator.toml"]                   # appended to command
    env = { ACTIVETELEOP_LOG = "info" }
    depends_on = ["uav-sim"]    # started once these services are ready
    ready = "liveliness"        # "liveliness" (default): ready once the Zenoh token
                                # keys.liveliness_key(vehicle, service) is seen (this
                                # service's vehicle and service fields);
                                # "started": ready as soon as the process runs
    ready_timeout_s = 15.0
    restart = "on-failure"      # "never" (default) | "on-failure"; an exit with code 0 is never
                                # restarted
    max_restarts = 5            # consecutive restarts before the launcher gives up (default 5)
    backoff = { initial_s = 0.5, factor = 2.0, max_s = 10.0, reset_after_s = 30.0 }
                                # delay before restart n = min(max_s, initial_s * factor**(n-1));
                                # a run longer than reset_after_s resets the count
    cwd = "."                   # working directory, relative to this file (default: the
                                # launcher's own working directory)
    nice = 10                   # 0 (default) .. 19: a lower CPU priority than the loops'
                                # (the recorder, viz), for the service and what it starts

Placeholders in command, args, env values and cwd: ``{python}`` (the launcher's interpreter),
``{stack_dir}`` (the folder of this file), ``{out}`` (the launcher's output folder; an error when
there is none), ``{vehicle}`` (the service's own vehicle, also in the values of the top-level
``[env]``) and ``{service}`` (the name of the service's table). Any other ``{word}`` is an error.
The launcher gives each service its vehicle in ``ACTIVETELEOP_VEHICLE`` and the name of its
table in ``ACTIVETELEOP_SERVICE``.

Errors name the field and the line: ``sim.toml, line 12: services.vision.restrat: unknown field``.
All the errors of a file are reported together in one :class:`StackError`.
"""

from __future__ import annotations

import math
import re
import shlex
import sys
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from activeteleop.protocol import keys
from activeteleop.services.runtime import zenoh_config
from activeteleop.services.runtime.settings import SettingsError, toml_type

DEFAULT_VEHICLE = "uav1"
RESTART_POLICIES = ("never", "on-failure")
READY_KINDS = ("liveliness", "started")
PLACEHOLDERS = ("python", "stack_dir", "out", "vehicle", "service")
_PLACEHOLDER = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")

KeyPath = tuple[str, ...]


class StackError(SettingsError):
    """A stack file that cannot be used; the message lists every problem, one per line."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


# ---- the model -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Backoff:
    initial_s: float = 0.5
    factor: float = 2.0
    max_s: float = 10.0
    reset_after_s: float = 30.0

    def delay(self, restart: int) -> float:
        """Delay before the restart number `restart` (1 for the first)."""
        delay = self.initial_s
        for _ in range(max(0, restart - 1)):
            if delay >= self.max_s:
                break
            delay *= self.factor
        return min(self.max_s, delay)


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    command: tuple[str, ...]  # command + args, placeholders not yet expanded
    env: Mapping[str, str] = field(default_factory=dict)
    depends_on: tuple[str, ...] = ()
    ready: str = "liveliness"
    ready_timeout_s: float = 15.0
    restart: str = "never"
    max_restarts: int = 5
    backoff: Backoff = field(default_factory=Backoff)
    cwd: str | None = None
    nice: int = 0           # added to the launcher's niceness (0..19: only lower priority)
    line: int | None = None  # of the service's table in the stack file
    vehicle: str = DEFAULT_VEHICLE  # its vehicle id (the stack's unless it names its own)
    service: str = ""       # the <service> of its keys and token ("": its name)

    def __post_init__(self) -> None:
        if not self.service:
            object.__setattr__(self, "service", self.name)

    def liveliness_key(self, instance: str | None = None) -> str:
        """The key of its liveliness token (of the start with that instance nonce)."""
        return keys.liveliness_key(self.vehicle, self.service, instance)


@dataclass(frozen=True)
class RouterSpec:
    role: str
    pki: Path
    local_port: int = 7448
    link_listen: tuple[str, ...] = ()
    link_connect: tuple[str, ...] = ()
    acl: bool = True


@dataclass(frozen=True)
class ZenohSpec:
    listen: tuple[str, ...] = ()            # (): the run's own bus (`bus`)
    connect: tuple[str, ...] = ()
    service_listen: tuple[str, ...] = ()
    config: Path | None = None
    router: RouterSpec | None = None
    bus: str = "tls"                        # the run's own bus: "tls" or "unix"


@dataclass(frozen=True)
class ShutdownSpec:
    sigint_s: float = 5.0
    sigterm_s: float = 3.0
    sigkill_s: float = 2.0


@dataclass(frozen=True)
class Stack:
    path: Path
    name: str
    vehicle: str
    services: Mapping[str, ServiceSpec]
    order: tuple[str, ...]  # a dependency order: every service after its dependencies
    env: Mapping[str, str] = field(default_factory=dict)
    zenoh: ZenohSpec = field(default_factory=ZenohSpec)
    shutdown: ShutdownSpec = field(default_factory=ShutdownSpec)
    duration_s: float | None = None

    @property
    def vehicles(self) -> tuple[str, ...]:
        """Every vehicle of the stack, once each: its own, then its services' (in order)."""
        return tuple(dict.fromkeys([self.vehicle, *(self.services[n].vehicle
                                                    for n in self.order)]))

    @property
    def stack_dir(self) -> Path:
        """The folder of the stack file (absolute)."""
        return self.path.resolve().parent

    def uses_out(self) -> bool:
        """Whether some service refers to {out}."""
        for spec in self.services.values():
            texts = [*spec.command, *self.env.values(), *spec.env.values(), spec.cwd or ""]
            if any("{out}" in t for t in texts):
                return True
        return False

    def expand(self, spec: ServiceSpec, text: str, out: Path | None) -> str:
        """`text` with its placeholders replaced (StackError for {out} without an out folder)."""
        values = {
            "python": sys.executable,
            "stack_dir": str(self.stack_dir),
            "vehicle": spec.vehicle,
            "service": spec.name,
            "out": None if out is None else str(out),
        }

        def sub(match: re.Match[str]) -> str:
            value = values[match.group(1)]
            if value is None:
                raise StackError([f"{self.path}: services.{spec.name} uses {{out}} but the "
                                  "launcher has no output folder (give --out)"])
            return value

        return _PLACEHOLDER.sub(sub, text)


# ---- finding lines in the source text ---------------------------------------------------------
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_BASIC_ESCAPES = {"b": "\b", "t": "\t", "n": "\n", "f": "\f", "r": "\r", '"': '"', "\\": "\\"}


def _skip_ws(text: str, i: int) -> int:
    while i < len(text) and text[i] in " \t":
        i += 1
    return i


def _parse_string(text: str, i: int) -> tuple[str, int] | None:
    """A basic ("...") or literal ('...') string starting at text[i]; (value, end)."""
    quote = text[i]
    out: list[str] = []
    j = i + 1
    while j < len(text):
        ch = text[j]
        if ch == quote:
            return "".join(out), j + 1
        if ch == "\\" and quote == '"' and j + 1 < len(text):
            nxt = text[j + 1]
            if nxt in "uU":
                width = 4 if nxt == "u" else 8
                try:
                    out.append(chr(int(text[j + 2:j + 2 + width], 16)))
                except ValueError:
                    return None
                j += 2 + width
                continue
            out.append(_BASIC_ESCAPES.get(nxt, nxt))
            j += 2
            continue
        out.append(ch)
        j += 1
    return None


def _parse_key(text: str, i: int) -> tuple[list[str], int] | None:
    """A (dotted) TOML key starting at text[i] (after whitespace); (parts, end)."""
    parts: list[str] = []
    while True:
        i = _skip_ws(text, i)
        if i >= len(text):
            return None
        if text[i] in "\"'":
            parsed = _parse_string(text, i)
            if parsed is None:
                return None
            part, i = parsed
        else:
            match = _BARE_KEY.match(text, i)
            if match is None:
                return None
            part, i = match.group(0), match.end()
        parts.append(part)
        i = _skip_ws(text, i)
        if i < len(text) and text[i] == ".":
            i += 1
            continue
        return parts, i


def _open_brackets(text: str) -> int:
    """How many more ``[`` than ``]`` a line has, outside strings and comments."""
    depth, i = 0, 0
    while i < len(text):
        ch = text[i]
        if ch in "\"'":
            parsed = _parse_string(text, i)
            if parsed is None:
                return depth
            i = parsed[1]
            continue
        if ch == "#":
            break
        depth += (ch == "[") - (ch == "]")
        i += 1
    return depth


class LineIndex:
    """Where each key path of a TOML document is first written (1-based lines).

    tomllib keeps no positions, so this scans the text: table headers and ``key = value`` lines
    (dotted keys included). Multi-line strings and the items of arrays across lines are
    skipped. For a path that is not written anywhere (a missing field, an implicit table)
    :meth:`line_of` gives the line of its nearest written parent; that is also the line of a key
    inside an inline table, which TOML writes on one line with its own key.
    """

    def __init__(self, text: str) -> None:
        self.lines: dict[KeyPath, int] = {}
        self._scan(text)

    def _record(self, path: KeyPath, lineno: int) -> None:
        for k in range(1, len(path) + 1):
            self.lines.setdefault(path[:k], lineno)

    def _scan(self, text: str) -> None:
        table: KeyPath = ()
        closing: str | None = None  # delimiter of the multi-line string we are in
        depth = 0  # brackets still open of the array we are in
        for lineno, raw in enumerate(text.splitlines(), start=1):
            if closing is not None:
                if closing in raw:
                    closing = None
                continue
            if depth > 0:
                depth += _open_brackets(raw)
                continue
            stripped = raw.lstrip()
            if stripped.startswith("["):
                start = 2 if stripped.startswith("[[") else 1
                parsed = _parse_key(stripped, start)
                if parsed is not None:
                    table = tuple(parsed[0])
                    self._record(table, lineno)
                continue
            parsed = _parse_key(stripped, 0)
            if parsed is None or parsed[1] >= len(stripped) or stripped[parsed[1]] != "=":
                continue
            path = table + tuple(parsed[0])
            self._record(path, lineno)
            value = stripped[parsed[1] + 1:].lstrip()
            if value.startswith("["):
                depth = _open_brackets(value)
            for delim in ('"""', "'''"):
                if value.startswith(delim) and value.count(delim) == 1:
                    closing = delim

    def line_of(self, path: KeyPath) -> int | None:
        for k in range(len(path), 0, -1):
            if path[:k] in self.lines:
                return self.lines[path[:k]]
        return None


# ---- validation -------------------------------------------------------------------------------
def _show(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def _dotted(path: KeyPath) -> str:
    return ".".join(p if _BARE_KEY.fullmatch(p) else f'"{p}"' for p in path)


_MISSING = object()


class _Checker:
    """Collects the problems of one file, each with the field and its line."""

    def __init__(self, path: Path, index: LineIndex) -> None:
        self.path = path
        self.index = index
        self._problems: list[tuple[int, str]] = []

    def error(self, path: KeyPath, message: str) -> None:
        line = self.index.line_of(path)
        where = f"{self.path}, line {line}" if line is not None else f"{self.path}"
        self._problems.append((line or 0, f"{where}: {_dotted(path)}: {message}"))

    @property
    def problems(self) -> list[str]:
        """The problems in the order of their lines."""
        return [text for _, text in sorted(self._problems, key=lambda p: p[0])]

    def known(self, table: Mapping[str, Any], path: KeyPath, fields: tuple[str, ...]) -> None:
        for name in table:
            if name not in fields:
                self.error(path + (name,), f"unknown field (known fields: {', '.join(fields)})")

    def table(self, parent: Mapping[str, Any], path: KeyPath) -> dict[str, Any]:
        value = parent.get(path[-1], _MISSING)
        if value is _MISSING:
            return {}
        if not isinstance(value, dict):
            self.error(path, f"must be a table, got {toml_type(value)} {_show(value)}")
            return {}
        return value

    def string(self, parent: Mapping[str, Any], path: KeyPath, default: str | None,
               choices: tuple[str, ...] | None = None,
               check: Callable[[str], str | None] | None = None) -> str | None:
        value = parent.get(path[-1], _MISSING)
        if value is _MISSING:
            return default
        if not isinstance(value, str):
            self.error(path, f"must be a string, got {toml_type(value)} {_show(value)}")
            return default
        if choices is not None and value not in choices:
            shown = " or ".join(_show(c) for c in choices)
            self.error(path, f"must be {shown}, got {_show(value)}")
            return default
        if check is not None and (problem := check(value)) is not None:
            self.error(path, problem)
            return default
        return value

    def number(self, parent: Mapping[str, Any], path: KeyPath, default: float | None,
               minimum: float = 0.0, strict: bool = True) -> float | None:
        value = parent.get(path[-1], _MISSING)
        if value is _MISSING:
            return default
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.error(path, f"must be a number, got {toml_type(value)} {_show(value)}")
            return default
        bad = value <= minimum if strict else value < minimum
        if not math.isfinite(value) or bad:
            relation = "greater than" if strict else "at least"
            self.error(path, f"must be a finite number {relation} {minimum:g}, got {value!r}")
            return default
        return float(value)

    def integer(self, parent: Mapping[str, Any], path: KeyPath, default: int,
                minimum: int = 0) -> int:
        value = parent.get(path[-1], _MISSING)
        if value is _MISSING:
            return default
        if isinstance(value, bool) or not isinstance(value, int):
            self.error(path, f"must be an integer, got {toml_type(value)} {_show(value)}")
            return default
        if value < minimum:
            self.error(path, f"must be at least {minimum}, got {value}")
            return default
        return value

    def string_list(self, parent: Mapping[str, Any], path: KeyPath) -> list[str] | None:
        value = parent.get(path[-1], _MISSING)
        if value is _MISSING:
            return []
        if not isinstance(value, list):
            self.error(path, f"must be an array of strings, got {toml_type(value)} {_show(value)}")
            return None
        for i, item in enumerate(value):
            if not isinstance(item, str):
                self.error(path, f"must be an array of strings, item {i} is "
                                 f"{toml_type(item)} {_show(item)}")
                return None
        return value

    def env(self, parent: Mapping[str, Any], path: KeyPath) -> dict[str, str]:
        table = self.table(parent, path)
        env: dict[str, str] = {}
        for name, value in table.items():
            if isinstance(value, bool) or not isinstance(value, str | int | float):
                self.error(path + (name,), f"an environment value must be a string or a number, "
                                           f"got {toml_type(value)} {_show(value)}")
                continue
            env[name] = value if isinstance(value, str) else str(value)
            self.placeholders(path + (name,), env[name])
        return env

    def placeholders(self, path: KeyPath, text: str) -> None:
        for match in _PLACEHOLDER.finditer(text):
            if match.group(1) not in PLACEHOLDERS:
                known = ", ".join("{" + p + "}" for p in PLACEHOLDERS)
                self.error(path, f"unknown placeholder {match.group(0)} (known: {known})")

    def endpoints(self, parent: Mapping[str, Any], path: KeyPath,
                  default: tuple[str, ...]) -> tuple[str, ...]:
        if path[-1] not in parent:
            return default
        values = self.string_list(parent, path)
        if values is None:
            return default
        for value in values:
            try:
                zenoh_config.check_endpoint(value)
            except ValueError as exc:
                self.error(path, str(exc))
                return default
        return tuple(values)


TOP_FIELDS = ("name", "vehicle", "duration_s", "ready_timeout_s", "env", "zenoh", "shutdown",
              "services")
#: A service's name: its log file's name, a chunk of its Zenoh keys.
SERVICE_NAME = re.compile(r"[a-z0-9-]+")
ZENOH_FIELDS = ("listen", "connect", "service_listen", "config", "router", "bus")
BUSES = ("tls", "unix")
ROUTER_FIELDS = ("role", "pki", "local_port", "link_listen", "link_connect", "acl")
ROLES = ("ground", "vehicle")
SHUTDOWN_FIELDS = ("sigint_s", "sigterm_s", "sigkill_s")
SERVICE_FIELDS = ("command", "args", "env", "vehicle", "service", "depends_on", "ready",
                  "ready_timeout_s", "restart", "max_restarts", "backoff", "cwd", "nice")
BACKOFF_FIELDS = ("initial_s", "factor", "max_s", "reset_after_s")
#: The largest niceness (the lowest priority) a service may be given.
MAX_NICE = 19


def _vehicle_problem(value: str) -> str | None:
    return keys.name_problem(value, "vehicle id")


def _token_service_problem(value: str) -> str | None:
    """What is wrong with `value` as the <service> of a token's key (keys' name rule)."""
    return keys.name_problem(value, "service")


def _service(c: _Checker, name: str, table: Any, default_timeout: float,
             default_vehicle: str) -> ServiceSpec | None:
    path: KeyPath = ("services", name)
    if not isinstance(table, dict):
        c.error(path, f"must be a table, got {toml_type(table)} {_show(table)}")
        return None
    c.known(table, path, SERVICE_FIELDS)
    ok = True
    if not SERVICE_NAME.fullmatch(name):
        c.error(path, f"the service name {name!r} must match {SERVICE_NAME.pattern} (it names "
                      "the service's log file and its Zenoh keys)")
        ok = False

    command: list[str] | None = None
    raw = table.get("command", _MISSING)
    if raw is _MISSING:
        c.error(path + ("command",), "missing: every service needs a command "
                                     '(a list of strings, or a string such as "python -m x")')
        ok = False
    elif isinstance(raw, str):
        try:
            command = shlex.split(raw)
        except ValueError as exc:
            c.error(path + ("command",), f"cannot be split like a shell command: {exc}")
            ok = False
    else:
        command = c.string_list(table, path + ("command",))
        ok = ok and command is not None
    if command is not None and not command:
        c.error(path + ("command",), "must not be empty")
        ok = False
    args = c.string_list(table, path + ("args",))
    ok = ok and args is not None
    argv = [*(command or []), *(args or [])]
    for i, text in enumerate(argv):
        c.placeholders(path + ("command" if i < len(command or []) else "args",), text)

    env = c.env(table, path + ("env",))
    vehicle = c.string(table, path + ("vehicle",), None, check=_vehicle_problem)
    token_service = c.string(table, path + ("service",), None, check=_token_service_problem)
    # a bad one is reported; without the service, no false clash of tokens is reported either
    ok = ok and ("vehicle" in table) == (vehicle is not None)
    ok = ok and ("service" in table) == (token_service is not None)
    depends = c.string_list(table, path + ("depends_on",))
    ready = c.string(table, path + ("ready",), "liveliness", READY_KINDS) or "liveliness"
    if ("service" not in table and ready == "liveliness" and SERVICE_NAME.fullmatch(name)
            and (problem := _token_service_problem(name)) is not None):
        c.error(path, f"{problem}: the name of a service ready by its liveliness token is the "
                      "<service> of the token's key, unless its service field names another")
        ok = False
    timeout = c.number(table, path + ("ready_timeout_s",), default_timeout)
    restart = c.string(table, path + ("restart",), "never", RESTART_POLICIES) or "never"
    max_restarts = c.integer(table, path + ("max_restarts",), 5)
    backoff_table = c.table(table, path + ("backoff",))
    bpath = path + ("backoff",)
    c.known(backoff_table, bpath, BACKOFF_FIELDS)
    d = Backoff()
    initial = c.number(backoff_table, bpath + ("initial_s",), d.initial_s, 0.0, strict=False)
    factor = c.number(backoff_table, bpath + ("factor",), d.factor, 1.0, strict=False)
    max_s = c.number(backoff_table, bpath + ("max_s",), max(d.max_s, initial or 0.0), 0.0,
                     strict=False)
    reset = c.number(backoff_table, bpath + ("reset_after_s",), d.reset_after_s, 0.0,
                     strict=False)
    if initial is not None and max_s is not None and max_s < initial:
        c.error(bpath + ("max_s",), f"must be at least initial_s ({initial:g}), got {max_s:g}")
    cwd = c.string(table, path + ("cwd",), None)
    if cwd is not None:
        c.placeholders(path + ("cwd",), cwd)
    nice = c.integer(table, path + ("nice",), 0)
    if nice > MAX_NICE:
        c.error(path + ("nice",), f"must be at most {MAX_NICE}, got {nice}")
        nice = 0
    if not ok:
        return None
    return ServiceSpec(
        name=name, command=tuple(argv), env=env, depends_on=tuple(depends or ()), ready=ready,
        ready_timeout_s=timeout or default_timeout, restart=restart, max_restarts=max_restarts,
        backoff=Backoff(initial or 0.0, factor or 1.0, max_s or 0.0, reset or 0.0),
        cwd=cwd, nice=nice, line=c.index.line_of(path),
        vehicle=vehicle or default_vehicle, service=token_service or name,
    )


def _distinct_tokens(c: _Checker, services: Mapping[str, ServiceSpec],
                     tables: Mapping[str, Any]) -> None:
    """No two services with the same vehicle and service: their keys and tokens would be
    the same, and the launcher could not tell whose token it sees."""
    seen: dict[tuple[str, str], str] = {}
    for name, spec in services.items():
        other = seen.setdefault((spec.vehicle, spec.service), name)
        if other == name:
            continue
        table = tables[name]
        where = next((("services", name, f) for f in ("service", "vehicle") if f in table),
                     ("services", name))
        c.error(where, f"vehicle {_show(spec.vehicle)} and service {_show(spec.service)} are "
                       f"also those of services.{other}: their keys and liveliness tokens "
                       f"({spec.liveliness_key()}) would be the same; give one of them "
                       "another vehicle or service")


def _order(c: _Checker, deps_of: Mapping[str, tuple[str, ...]]) -> tuple[str, ...]:
    """A dependency order (file order where free); cycles and unknown names are errors.

    `deps_of` gives the dependencies of every service table of the file, valid or not, so that
    a cycle is reported even through a service with another problem.
    """
    for name, deps in deps_of.items():
        where = ("services", name, "depends_on")
        for dep in deps:
            if dep not in deps_of:
                known = ", ".join(deps_of)  # never empty: the service itself is in it
                c.error(where, f"unknown service {_show(dep)} (services in this file: {known})")
            elif dep == name:
                c.error(where, "a service cannot depend on itself")
    order: list[str] = []
    state: dict[str, str] = {}  # "visiting" | "done"
    reported: set[frozenset[str]] = set()

    def visit(name: str, trail: list[str]) -> None:
        if state.get(name) == "done":
            return
        if state.get(name) == "visiting":
            cycle = trail[trail.index(name):] + [name]
            if frozenset(cycle) not in reported:
                reported.add(frozenset(cycle))
                c.error(("services", cycle[0], "depends_on"),
                        f"dependency cycle: {' -> '.join(cycle)}")
            return
        state[name] = "visiting"
        for dep in deps_of[name]:
            if dep in deps_of and dep != name:
                visit(dep, trail + [name])
        state[name] = "done"
        order.append(name)

    for name in deps_of:
        visit(name, [])
    return tuple(order)


def parse_stack(text: str, path: Path | str = "<stack>") -> Stack:
    """Parse and validate the text of a stack file; StackError lists every problem."""
    path = Path(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        found = re.search(r"\(at line (\d+)", str(exc))
        where = f"{path}, line {found.group(1)}" if found else f"{path}"
        raise StackError([f"{where}: not valid TOML: {exc}"]) from None
    c = _Checker(path, LineIndex(text))
    c.known(data, (), TOP_FIELDS)
    name = c.string(data, ("name",), path.stem) or path.stem
    vehicle = c.string(data, ("vehicle",), DEFAULT_VEHICLE,
                       check=_vehicle_problem) or DEFAULT_VEHICLE
    duration = c.number(data, ("duration_s",), None)
    default_timeout = c.number(data, ("ready_timeout_s",), 15.0) or 15.0
    env = c.env(data, ("env",))

    zt = c.table(data, ("zenoh",))
    c.known(zt, ("zenoh",), ZENOH_FIELDS)
    zd = ZenohSpec()
    listen = c.endpoints(zt, ("zenoh", "listen"), zd.listen)
    if zt.get("listen") == []:
        c.error(("zenoh", "listen"), "the launcher needs at least one endpoint to listen on "
                "(leave listen out for the run's own Unix-socket bus)")
    connect = c.endpoints(zt, ("zenoh", "connect"), zd.connect)
    service_listen = c.endpoints(zt, ("zenoh", "service_listen"), zd.service_listen)
    zconfig = c.string(zt, ("zenoh", "config"), None)
    bus = c.string(zt, ("zenoh", "bus"), zd.bus) or zd.bus
    if bus not in BUSES:
        c.error(("zenoh", "bus"), f"must be one of {', '.join(BUSES)}, got {bus!r}")
    zenoh_spec = ZenohSpec(listen, connect, service_listen,
                           None if zconfig is None else (path.parent / zconfig).resolve(),
                           _router(c, path, zt), bus)
    if zenoh_spec.config is not None and not zenoh_spec.config.is_file():
        c.error(("zenoh", "config"), f"no such file: {zenoh_spec.config}")

    st = c.table(data, ("shutdown",))
    c.known(st, ("shutdown",), SHUTDOWN_FIELDS)
    sd = ShutdownSpec()
    shutdown = ShutdownSpec(
        c.number(st, ("shutdown", "sigint_s"), sd.sigint_s, 0.0, strict=False) or 0.0,
        c.number(st, ("shutdown", "sigterm_s"), sd.sigterm_s, 0.0, strict=False) or 0.0,
        c.number(st, ("shutdown", "sigkill_s"), sd.sigkill_s) or sd.sigkill_s,
    )

    services: dict[str, ServiceSpec] = {}
    if "services" not in data:
        c.error(("services",), "missing: a stack needs at least one [services.<name>] table")
    table = c.table(data, ("services",))
    if "services" in data and isinstance(data["services"], dict) and not table:
        c.error(("services",), "no services: add at least one [services.<name>] table")
    for sname, stable in table.items():
        spec = _service(c, sname, stable, default_timeout, vehicle)
        if spec is not None:
            services[sname] = spec
    _distinct_tokens(c, services, table)
    deps_of: dict[str, tuple[str, ...]] = {}
    for sname, stable in table.items():
        raw = stable.get("depends_on", []) if isinstance(stable, dict) else []
        ok = isinstance(raw, list) and all(isinstance(d, str) for d in raw)
        deps_of[sname] = tuple(raw) if ok else ()
    order = _order(c, deps_of)
    if c.problems:
        raise StackError(c.problems)
    return Stack(path=path, name=name, vehicle=vehicle, services=services, order=order, env=env,
                 zenoh=zenoh_spec, shutdown=shutdown, duration_s=duration)


def _router(c: _Checker, path: Path, zt: Mapping[str, Any]) -> RouterSpec | None:
    if "router" not in zt:
        return None
    where = ("zenoh", "router")
    rt = c.table(zt, where)
    c.known(rt, where, ROUTER_FIELDS)
    if "role" not in rt:
        c.error(where + ("role",), f"missing: {' or '.join(ROLES)}")
    role = c.string(rt, where + ("role",), "ground", choices=ROLES) or "ground"
    pki_dir = c.string(rt, where + ("pki",), "pki") or "pki"
    local_port = c.integer(rt, where + ("local_port",), 7448)
    if local_port > 65535:
        c.error(where + ("local_port",), f"must be a TCP port (0..65535), got {local_port}")
    listen = c.endpoints(rt, where + ("link_listen",), ())
    connect = c.endpoints(rt, where + ("link_connect",), ())
    for name, endpoints in (("link_listen", listen), ("link_connect", connect)):
        for endpoint in endpoints:
            if not endpoint.startswith("tls/"):
                c.error(where + (name,), f"{endpoint!r}: only tls/ endpoints cross hosts")
    acl = rt.get("acl", True)
    if not isinstance(acl, bool):
        c.error(where + ("acl",), f"must be true or false, got {toml_type(acl)} {_show(acl)}")
        acl = True
    return RouterSpec(role, (path.parent / pki_dir).resolve(), local_port, listen, connect, acl)


def load_stack(path: Path | str) -> Stack:
    """Read and validate a stack file (StackError if it is unreadable or invalid)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise StackError([f"{path}: cannot read the stack file: {exc}"]) from None
    return parse_stack(text, path)
