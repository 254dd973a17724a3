"""The table of Zenoh key expressions: the one place where keys are spelled.

Every key carries the protocol version and the vehicle id, so several UAVs can share one bus:
``activeteleop/v1/<vehicle>/<service>/<topic>``. Liveliness tokens use the topic ``alive``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "activeteleop"
VERSION = "v1"

#: Topics published on the bus, by publishing service.
TOPICS: dict[str, tuple[str, ...]] = {
    "master": ("command", "state", "device-force"),
    "uav-sim": ("state", "gps", "velocity", "camera/image", "camera/calibration", "truth"),
    "vision": ("bearings",),
    "estimator": ("force", "map"),
    "operator": ("vehicle-command", "input"),
    "device": ("state",),
    "mavlink-bridge": ("vehicle",),
    "preview": ("image",),
    "map": ("world",),
    "group": ("force", "state"),
}

#: The vehicle id under which a service of the whole fleet publishes (the map service's
#: ``activeteleop/v1/fleet/map/world``); never a vehicle's own id.
FLEET = "fleet"

SERVICES = tuple(TOPICS) + ("recorder", "camera", "viz", "link", "operator-console", "input")

#: Topic on which every service publishes its ServiceStatus (drop counters and health).
STATUS_TOPIC = "status"
#: Key under a service that answers queries with its settings (runtime/live_settings.py).
SETTINGS_TOPIC = "settings"


@dataclass(frozen=True)
class Qos:
    """How Zenoh carries a key family (names of zenoh.Priority and zenoh.CongestionControl):
    priority, express (sent at once, not batched) and what a congested link does."""

    priority: str = "DATA"
    express: bool = False
    congestion: str = "DROP"


#: What steers the vehicle or the operator's hand goes first, unbatched, and is dropped rather
#: than queued when the link is congested (a late command is worse than none: the receivers
#: time out to safe values). Images go last, dropped under congestion; the rest is Zenoh's
#: default (DATA, batched, dropped).
CONTROL_QOS = Qos("REAL_TIME", express=True, congestion="DROP")
IMAGE_QOS = Qos("DATA_LOW", express=False, congestion="DROP")
DEFAULT_QOS = Qos()
QOS: dict[tuple[str, str], Qos] = {
    ("master", "command"): CONTROL_QOS,
    ("estimator", "force"): CONTROL_QOS,
    ("group", "force"): CONTROL_QOS,
    ("operator", "vehicle-command"): CONTROL_QOS,
    ("operator", "input"): CONTROL_QOS,
    ("device", "state"): CONTROL_QOS,
    ("master", "device-force"): CONTROL_QOS,
    ("uav-sim", "camera/image"): IMAGE_QOS,
    ("preview", "image"): IMAGE_QOS,
}


def qos(service: str, topic: str) -> Qos:
    """The QoS of a topic of the table (DEFAULT_QOS for the others)."""
    return QOS.get((service, topic), DEFAULT_QOS)


_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


def is_name(part: str) -> bool:
    """Whether part may be a vehicle id, a service or a topic part of a key."""
    return isinstance(part, str) and _NAME.fullmatch(part) is not None


def name_problem(part: str, what: str) -> str | None:
    """What is wrong with part as a key's `what` ("vehicle id", "service", ...), or None."""
    if is_name(part):
        return None
    return f"{what} {part!r} must match {_NAME.pattern} (no '/', '*', '$', '#')"


def _check(part: str, what: str) -> str:
    problem = name_problem(part, what)
    if problem is not None:
        raise ValueError(problem)
    return part


def key(vehicle: str, service: str, topic: str) -> str:
    """The key expression of one topic, e.g. key('uav1', 'estimator', 'force')."""
    _check(vehicle, "vehicle id")
    _check(service, "service")
    for part in topic.split("/"):
        _check(part, "topic part")
    return f"{PREFIX}/{VERSION}/{vehicle}/{service}/{topic}"


def liveliness_key(vehicle: str, service: str, instance: str | None = None) -> str:
    """The key of a service's liveliness token: ``.../<service>/alive``, or with the instance
    nonce the launcher gives each start (``ACTIVETELEOP_INSTANCE``) ``.../alive/<instance>``, so
    that the token of an earlier instance, lost late, is not taken for the new one's."""
    if instance is None:
        return key(vehicle, service, "alive")
    return key(vehicle, service, f"alive/{_check(instance, 'instance')}")


def all_liveliness(vehicle: str = "*") -> str:
    """Key expression matching the liveliness tokens (with or without an instance) of every
    service (of one vehicle)."""
    if vehicle != "*":
        _check(vehicle, "vehicle id")
    return f"{PREFIX}/{VERSION}/{vehicle}/*/alive/**"


def parse_liveliness(key_expr: str) -> tuple[str, str, str | None]:
    """(vehicle, service, instance or None) of a liveliness token's key; ValueError otherwise."""
    vehicle, service, topic = parse(key_expr)
    parts = topic.split("/")
    if parts[0] != "alive" or len(parts) > 2:
        raise ValueError(f"not a liveliness key: {key_expr!r}")
    return vehicle, service, parts[1] if len(parts) == 2 else None


def parse(key_expr: str) -> tuple[str, str, str]:
    """(vehicle, service, topic) of a concrete key; ValueError for a foreign key."""
    parts = key_expr.split("/")
    if len(parts) < 5 or parts[0] != PREFIX or parts[1] != VERSION:
        raise ValueError(f"not an {PREFIX}/{VERSION} key: {key_expr!r}")
    return parts[2], parts[3], "/".join(parts[4:])


#: Who may produce a key (services/runtime/producers.py): one producer per vehicle (the
#: default), one per source name (the pilot's input: the master picks its source by
#: header.source), or any number (operator vehicle commands, events sent by several tools).
ONE_SOURCE = "one"
PER_SOURCE = "per-source"
ANY_SOURCE = "any"
SOURCE_POLICIES = (ONE_SOURCE, PER_SOURCE, ANY_SOURCE)
SOURCE_POLICY: dict[tuple[str, str], str] = {
    ("operator", "input"): PER_SOURCE,
    ("operator", "vehicle-command"): ANY_SOURCE,
}


def source_policy(service: str, topic: str) -> str:
    """The source policy of a topic (ONE_SOURCE unless the table says otherwise; a service's
    status is its own)."""
    if topic == STATUS_TOPIC:
        return ANY_SOURCE
    return SOURCE_POLICY.get((service, topic), ONE_SOURCE)


CLAIM = "claim"


def claim_key(key_expr: str, service: str, instance: str, started_ns: int, stack: str,
              host: str) -> str:
    """The liveliness token of a producer's claim of a key:
    ``<key>/claim/<service>/<instance>/<started_ns>/<stack>/<host>``."""
    parse(key_expr)
    _check(service, "service")
    _check(instance, "instance")
    for part, what in ((stack, "stack"), (host, "host")):
        if not part or any(c in part for c in "/*$#?"):
            raise ValueError(f"{what} {part!r} cannot be a key chunk")
    return f"{key_expr}/{CLAIM}/{service}/{instance}/{int(started_ns)}/{stack}/{host}"


def claims_of(key_expr: str) -> str:
    """Key expression of every producer's claim of one key."""
    return f"{key_expr}/{CLAIM}/*/*/*/*/*"


def all_claims(vehicle: str = "*") -> str:
    """Key expression of every claim of one vehicle's keys (or of every vehicle's)."""
    if vehicle != "*":
        _check(vehicle, "vehicle id")
    return f"{PREFIX}/{VERSION}/{vehicle}/**/{CLAIM}/*/*/*/*/*"


def parse_claim(token_key: str) -> tuple[str, str, str, int, str, str]:
    """(key, service, instance, started_ns, stack, host) of a claim's token key."""
    parts = token_key.split("/")
    if len(parts) < 11 or parts[-6] != CLAIM or not parts[-3].isdigit():
        raise ValueError(f"not a claim key: {token_key!r}")
    key_expr = "/".join(parts[:-6])
    parse(key_expr)
    return key_expr, parts[-5], parts[-4], int(parts[-3]), parts[-2], parts[-1]
