"""The shipped stacks: stack files (``<name>.toml``), service configs (``config/``) and the
Foxglove layout (``foxglove/``). The repository's ``deploy/`` folder, installed as package data."""

from __future__ import annotations

from pathlib import Path

#: This folder, in the checkout or in the installed package.
DIR = Path(__file__).resolve().parent


def stack_names() -> list[str]:
    """The names of the shipped stacks (``sim`` for ``sim.toml``)."""
    return sorted(path.stem for path in DIR.glob("*.toml"))


def stack_path(stack: str | Path) -> Path:
    """A stack file given by its path, or by the name of a shipped stack (``sim`` or ``sim.toml``).

    A path that exists wins; a bare name (no folder) is looked up among the shipped stacks."""
    path = Path(stack)
    if path.is_file():
        return path
    if path.name == str(stack):
        shipped = DIR / (path.name if path.suffix == ".toml" else f"{path.name}.toml")
        if shipped.is_file():
            return shipped
    raise FileNotFoundError(f"no stack file {str(stack)!r}; the shipped stacks are "
                            f"{', '.join(stack_names())} (activeteleop up NAME)")
