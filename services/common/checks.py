"""Checks of configuration dataclasses: a bad value is refused naming its class and field."""

from __future__ import annotations

import math
from collections.abc import Iterable


def require_positive(instance: object, names: Iterable[str]) -> None:
    """ValueError unless every named field of instance is a finite number > 0."""
    for name in names:
        value = getattr(instance, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{type(instance).__name__}.{name} must be finite and > 0, "
                             f"got {value}")


def require_non_negative(instance: object, names: Iterable[str]) -> None:
    """ValueError unless every named field of instance is a finite number >= 0."""
    for name in names:
        value = getattr(instance, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{type(instance).__name__}.{name} must be finite and >= 0, "
                             f"got {value}")
