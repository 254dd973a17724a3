"""Who may put and subscribe what: the role table of the access control, next to the key table
(keys.py), so that the two cannot drift (docs/security.md).

A role is a host: ``ground`` (the master station, the operator's console and input devices, an
external haptic master's driver, the fleet's map) or ``vehicle`` (the simulator or the MAVLink
bridge, the camera, vision and the estimator). A role puts the topics of the services it runs
(keys.TOPICS) and its services' status, and subscribes to what its services read from the other
host. Every certificate's common name is a role (tools/hosts/pki.py); the routers match it.

`access_control()` is the Zenoh 1.x ``access_control`` section for a router: default deny, and
for each role the puts it may send in (ingress) and receive (egress), the subscriptions it may
declare in and be declared to, and the liveliness tokens of its services.
"""

from __future__ import annotations

from activeteleop.protocol import keys

#: The host role each publishing service runs on.
SERVICE_ROLE: dict[str, str] = {
    "master": "ground",
    "operator": "ground",
    "device": "ground",
    "uav-sim": "vehicle",
    "vision": "vehicle",
    "estimator": "vehicle",
    "mavlink-bridge": "vehicle",
    "preview": "vehicle",
    "map": "ground",
    "group": "ground",
}

#: What each role's services read from the other host, by (service, topic).
READS: dict[str, tuple[tuple[str, str], ...]] = {
    "ground": (
        ("estimator", "force"), ("estimator", "map"), ("uav-sim", "state"), ("uav-sim", "gps"),
        ("uav-sim", "camera/calibration"), ("uav-sim", "truth"), ("vision", "bearings"),
        ("mavlink-bridge", "vehicle"), ("preview", "image"),
    ),
    "vehicle": (("master", "command"), ("operator", "vehicle-command")),
}

#: Services whose ServiceStatus and liveliness each role carries (besides SERVICE_ROLE's).
STATUS_ONLY: dict[str, tuple[str, ...]] = {
    "ground": ("operator-console", "input", "recorder", "viz", "link"),
    "vehicle": ("camera",),
}

ROLES = ("ground", "vehicle")
_ANY_VEHICLE = "*"


def _key(service: str, topic: str) -> str:
    return f"{keys.PREFIX}/{keys.VERSION}/{_ANY_VEHICLE}/{service}/{topic}"


def services_of(role: str) -> tuple[str, ...]:
    """The services a role runs (publishers of keys.TOPICS and the status-only ones)."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r} (roles: {', '.join(ROLES)})")
    return tuple(s for s, r in SERVICE_ROLE.items() if r == role) + STATUS_ONLY[role]


def puts(role: str) -> list[str]:
    """The key expressions a role may put: its services' topics and status."""
    out = [_key(service, topic) for service in services_of(role)
           for topic in keys.TOPICS.get(service, ())]
    return out + [_key(service, keys.STATUS_TOPIC) for service in services_of(role)]


def reads(role: str) -> list[str]:
    """The key expressions a role may subscribe to: what its services read from the other."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r} (roles: {', '.join(ROLES)})")
    other = [r for r in ROLES if r != role][0]
    return ([_key(service, topic) for service, topic in READS[role]]
            + [_key(service, keys.STATUS_TOPIC) for service in services_of(other)])


def liveliness(role: str) -> list[str]:
    """The liveliness tokens a role's services declare: their own, and their claims of the
    topics they produce (services/runtime/producers.py)."""
    return ([_key(service, "alive/**") for service in services_of(role)]
            + [_key(service, f"{topic}/{keys.CLAIM}/**") for service in services_of(role)
               for topic in keys.TOPICS.get(service, ())])


def settings_keys(role: str) -> list[str]:
    """The settings queryables of a role's services (services/runtime/live_settings.py)."""
    return [_key(service, keys.SETTINGS_TOPIC) for service in services_of(role)]


ALL_SETTINGS = _key("*", keys.SETTINGS_TOPIC)
CLOCK = "clock"
EVERYTHING = f"{keys.PREFIX}/**"


def clock_key(role: str) -> str:
    """A host's clock, answered by its router (services/runtime/clock_sync.py). Of the host,
    not of a vehicle: a ground station that runs under a vehicle id of its own behind the link
    relay (services/link) has the same clock."""
    return f"{keys.PREFIX}/{keys.VERSION}/hosts/{role}/{CLOCK}"


def access_control(roles: tuple[str, ...] = ROLES, local_role: str | None = None) -> dict:
    """The ``access_control`` section of a router's Zenoh config (module docstring).

    Puts are checked both ways by key; declarations of subscribers are allowed to every known
    role on the project's keys, since a subscription is checked as a whole key expression (a
    service's ``<service>/*`` or the recorder's ``**`` would be refused entirely) and what it
    may receive is decided by the puts' egress rules. The router's own host (`local_role`)
    receives everything but still puts only its own topics."""
    rules, policies = [], []
    for role in roles:
        other = [r for r in ROLES if r != role][0]
        local = role == local_role
        grants = {
            "puts-in": (["put", "delete"], ["ingress"], puts(role)),
            "puts-out": (["put", "delete"], ["egress"], [EVERYTHING] if local else reads(role)),
            "subscriptions": (["declare_subscriber", "declare_liveliness_subscriber"],
                              ["ingress", "egress"], [EVERYTHING]),
            "liveliness-in": (["liveliness_token"], ["ingress"], liveliness(role)),
            "liveliness-out": (["liveliness_token"], ["egress"],
                               [EVERYTHING] if local else liveliness(other)),
            "liveliness-query": (["liveliness_query"], ["ingress", "egress"], [EVERYTHING]),
            "replies-in": (["reply"], ["ingress"],
                           liveliness(role) + [clock_key(role)] + settings_keys(role)),
            "replies-out": (["reply"], ["egress"], [EVERYTHING]),
            "clock-serve-in": (["declare_queryable"], ["ingress"], [clock_key(role)]),
            "clock-serve-out": (["declare_queryable"], ["egress"], [clock_key("*")]),
            "clock-ask": (["query"], ["ingress", "egress"], [clock_key("*")]),
            "settings-serve-in": (["declare_queryable"], ["ingress"], settings_keys(role)),
            "settings-serve-out": (["declare_queryable"], ["egress"], [ALL_SETTINGS]),
            "settings-ask": (["query"], ["ingress", "egress"], [ALL_SETTINGS]),
        }
        ids = []
        for name, (messages, flows, key_exprs) in grants.items():
            rule_id = f"{role}-{name}"
            rules.append({"id": rule_id, "messages": messages, "flows": flows,
                          "permission": "allow", "key_exprs": key_exprs})
            ids.append(rule_id)
        policies.append({"id": f"{role}-policy", "rules": ids, "subjects": [role]})
    subjects = [{"id": role, "cert_common_names": [role]} for role in roles]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
