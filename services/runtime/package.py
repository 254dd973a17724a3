"""The installed package: its version, for `--version`, recordings' metadata and exports."""

from __future__ import annotations


def installed_version() -> str:
    """The installed package's version, or "unknown" for a source tree never installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("activeteleop")
    except PackageNotFoundError:
        return "unknown"
