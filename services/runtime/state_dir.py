"""The run's private folder (``ACTIVETELEOP_STATE_DIR``, made by the launcher for each run,
0700, removed at its end): where a service keeps what its restart resumes from (issue 25:
faults lose nothing). A file there is written whole or not at all (`write_json`)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from activeteleop.services.runtime import zenoh_config


def path(name: str, env: Mapping[str, str] | None = None) -> Path | None:
    """The file `name` in the run's folder; None for a process the launcher did not start."""
    env = os.environ if env is None else env
    folder = env.get(zenoh_config.ENV_STATE_DIR)
    return Path(folder) / name if folder else None


def restarted(env: Mapping[str, str] | None = None) -> bool:
    """Whether this process is a launcher's restart of an earlier instance."""
    env = os.environ if env is None else env
    return bool(env.get(zenoh_config.ENV_REPLACES))


def write_json(target: Path, value: Any) -> None:
    """value as JSON in target, atomically (a temporary file renamed over it)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(value, f)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read_json(target: Path) -> Any | None:
    """The JSON in target; None when it is missing or unreadable."""
    try:
        return json.loads(target.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
