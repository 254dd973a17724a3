"""The live settings of every running service as Foxglove parameters (read-only).

The viz service asks the bus (runtime/live_settings.py) at each Get Parameters request and
names each setting ``<vehicle>/<service>/<field>``, e.g. ``uav1/estimator/gain``
(``<service>@<instance>`` only when several instances of one service answer: the launcher
names each run of a service, and a name should not change with a restart). Numbers are
float64 (an integer-valued float stays a float), lists of numbers float64 arrays, booleans,
strings and lists of strings as they are; other values (tables, mixed lists) are their JSON
text. Settings are what a service started with: a Set Parameters request changes nothing
and is answered with the values in effect.
"""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

from foxglove import Parameter, ParameterType


def parameter_name(vehicle: str, service: str, instance: str, field: str) -> str:
    return f"{vehicle}/{service}{'@' + instance if instance else ''}/{field}"


def parameter(name: str, value: Any) -> Parameter:
    """A Parameter holding one setting's value (module doc)."""
    if value is None or isinstance(value, bool | str):
        return Parameter(name, value=value)
    if isinstance(value, int | float):
        return Parameter(name, value=float(value), type=ParameterType.Float64)
    if isinstance(value, list) and value and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        return Parameter(name, value=[float(v) for v in value],
                         type=ParameterType.Float64Array)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return Parameter(name, value=list(value))
    return Parameter(name, value=json.dumps(value))


def settings_parameters(answers: dict[tuple[str, str, str], dict[str, Any]],
                        names: list[str] | None = None) -> list[Parameter]:
    """The parameters of live_settings.ask's answers, sorted by name; only `names` if given."""
    wanted = set(names or ())
    runs = Counter((vehicle, service) for vehicle, service, _ in answers)
    out = []
    for (vehicle, service, instance), settings in answers.items():
        shown = instance if runs[(vehicle, service)] > 1 else ""
        for field, value in settings.items():
            name = parameter_name(vehicle, service, shown, field)
            if not wanted or name in wanted:
                out.append(parameter(name, value))
    return sorted(out, key=lambda p: p.name)
