"""Every service's settings, as it runs them, on the bus: a Zenoh queryable per service.

A service answers a query of ``activeteleop/v1/<vehicle>/<service>/settings`` with the JSON of
its settings object (the checked dataclass it runs with; tuples as lists, paths and other
values as strings), with its instance name. `ask` collects the answers of every running
service, e.g. for the viz service's Foxglove parameters (``uav1/estimator/k_a``). The access
control lets a host serve its own services' settings and either host ask (protocol/access.py).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from typing import Any

from activeteleop.protocol import keys

ALL = f"{keys.PREFIX}/{keys.VERSION}/*/*/{keys.SETTINGS_TOPIC}"
_log = logging.getLogger(__name__)


def settings_dict(settings: Any) -> dict[str, Any]:
    """The fields of a settings dataclass (or a mapping) as JSON-ready values."""
    values = dataclasses.asdict(settings) if dataclasses.is_dataclass(settings) else dict(settings)
    return json.loads(json.dumps(values, default=str))


def serve(session, key: str, settings: Any, instance: str | None = None):
    """Declare the queryable of one service's settings; returns it (undeclare to stop)."""
    payload = json.dumps({"instance": instance or "", "settings": settings_dict(settings)})

    def on_query(query) -> None:
        query.reply(key, payload.encode())

    return session.declare_queryable(key, on_query)


def ask(session, key_expr: str = ALL, timeout_s: float = 1.0
        ) -> dict[tuple[str, str, str], dict[str, Any]]:
    """(vehicle, service, instance) -> settings of every service that answers in time;
    malformed answers are logged and left out."""
    out: dict[tuple[str, str, str], dict[str, Any]] = {}
    for reply in session.get(key_expr, timeout=timeout_s):
        try:
            sample = reply.ok
            vehicle, service, _ = keys.parse(str(sample.key_expr))
            body = json.loads(sample.payload.to_bytes())
            out[(vehicle, service, str(body.get("instance", "")))] = dict(body["settings"])
        except Exception as exc:  # an error reply, a foreign answer
            _log.warning("settings reply left out: %s", exc)
    return out
