"""The launcher: `activeteleop up STACK.toml` starts, watches and stops a stack of services.

- :mod:`activeteleop.tools.launcher.stack`: the stack file format, parsing and validation;
- :mod:`activeteleop.tools.launcher.supervisor`: process supervision and :func:`up`;
- :mod:`activeteleop.services.runtime.zenoh_config` (below the launcher, so services use it too):
  the loopback Zenoh peer configuration.

Imports are lazy so that a service importing ``zenoh_config`` does not load the supervisor.
"""

from __future__ import annotations

from pathlib import Path


def up(stack_path: Path, duration_s: float | None = None, out_dir: Path | None = None) -> int:
    """Run a stack file; see :func:`activeteleop.tools.launcher.supervisor.up`."""
    from activeteleop.tools.launcher.supervisor import up as _up

    return _up(stack_path, duration_s, out_dir)


__all__ = ["up"]
