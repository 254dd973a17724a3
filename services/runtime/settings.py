"""Settings files: TOML read into a service's typed settings class, refusing what it does not know.

A service's ``--config`` file configures that one service: its table ``[<service>]``, and keys at
the top level (which apply to it as well; the table wins). Anything else is refused, each with
a :class:`SettingsError` whose one line names the file, the table and the key:

- a table other than the service's (``[mastr]``: a typo, or another service's file);
- a key the settings class does not have, at the top level or in the table;
- a value of the wrong type. The types are the settings dataclass's annotations, checked and
  converted by msgspec (an integer is taken for a float, a TOML array for a tuple; a bool is
  not an integer), and a float must be finite (TOML has ``nan`` and ``inf``).

What a value means (a rate above zero, a known mode) is the service's own ``check_settings``.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

import msgspec

T = TypeVar("T")

_AT = re.compile(r"^(?P<what>.*) - at `\$(?P<where>[^`]*)`$")


class SettingsError(ValueError):
    """A settings or stack file a user must fix; the message says where, on one line each."""


def read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML document at path; SettingsError if it cannot be read or is not TOML."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SettingsError(f"{path}: cannot read the settings file: {reason}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{path}: not valid TOML: {exc}") from None


def _known(cls: type) -> list[str]:
    return [f.name for f in fields(cls)]


def load_checked(path: str | Path | None, service: str, defaults: T,
                 check: Callable[[T], T]) -> T:
    """`load_settings`, then the service's check of the values; a value it refuses is a
    SettingsError naming the file (the check's message names the field)."""
    s = load_settings(path, service, defaults)
    try:
        return check(s)
    except ValueError as exc:
        raise SettingsError(f"{path}: {exc}" if path is not None else str(exc)) from None


def load_settings(path: str | Path | None, service: str, defaults: T) -> T:
    """`defaults` (a settings dataclass instance) updated from the file at path (module doc);
    None: the defaults."""
    if not is_dataclass(defaults) or isinstance(defaults, type):
        raise TypeError("defaults must be a dataclass instance")
    if path is None:
        return defaults
    data = read_toml(path)
    known = _known(type(defaults))
    for name, value in data.items():
        if isinstance(value, dict) and name != service:
            raise SettingsError(
                f"{path}: unknown table [{name}]: this file configures {service}, whose "
                f"settings go in [{service}] (or at the top level)")
    table = data.get(service, {})
    if not isinstance(table, dict):
        raise SettingsError(f"{path}: {service} must be a table, got {toml_type(table)} "
                            f"{table!r}")
    top = {k: v for k, v in data.items() if k != service}
    for where, entries in (("top level", top), (service, table)):
        for key in entries:
            if key not in known:
                raise SettingsError(f"{path}: {where}: unknown key {key!r} (the settings of "
                                    f"{service}: {', '.join(known)})")
    return convert({**top, **table}, defaults, f"{path}: {service}")


def convert(values: Mapping[str, Any], defaults: T, where: str) -> T:
    """`defaults` with `values` put in, each checked against the settings class's annotation;
    SettingsError naming ``<where>.<key>``. Keys must be fields of the class."""
    merged = {name: getattr(defaults, name) for name in _known(type(defaults))} | dict(values)
    try:
        result = msgspec.convert(merged, type(defaults))
    except msgspec.ValidationError as exc:
        match = _AT.match(str(exc))
        what, at = (match["what"], match["where"]) if match else (str(exc), "")
        key = at.lstrip(".").split("[", 1)[0]
        shown = f" ({merged[key]!r})" if key in values else ""
        raise SettingsError(f"{where}{at}: {_plain(what)}{shown}") from None
    for name in values:
        value = getattr(result, name)
        if isinstance(value, float) and not math.isfinite(value):
            raise SettingsError(f"{where}.{name}: must be a finite number, got {value!r}")
    return result


_WORDS = {"str": "a string", "int": "an integer", "float": "a number", "bool": "true or false",
          "array": "an array", "object": "a table", "null": "nothing"}
_QUOTED_TYPES = re.compile(r"`([^`]+)`")


def _plain(message: str) -> str:
    """msgspec's message in the words of a settings file: `str` -> a string, `int | str` ->
    an integer or a string, and so on."""
    def words(match: re.Match) -> str:
        return " or ".join(_WORDS.get(t.strip(), t.strip()) for t in match[1].split("|"))

    return _QUOTED_TYPES.sub(words, message[:1].lower() + message[1:])


def toml_type(value: Any) -> str:
    """The TOML name of a value's type, for messages ("integer", "table", ...)."""
    for kind, word in ((bool, "boolean"), (int, "integer"), (float, "float"), (str, "string"),
                       (list, "array"), (dict, "table")):
        if isinstance(value, kind):
            return word
    return type(value).__name__  # dates and times
