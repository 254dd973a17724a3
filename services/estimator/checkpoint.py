"""The estimator's checkpoint (issue 25, faults lose nothing): its map and feature list (ids,
states, covariances, world estimates, neighbour snapshots, re-initialisation counts) and its
navigation filter, written at least once a second so that a restarted estimator resumes where
the killed one was (EstimatorNode.checkpoint and .resume).

The file is NumPy's ``.npz`` (no pickles: `read` refuses object arrays), written atomically:
into a temporary file in the same folder, flushed to the disk, then renamed over the old one,
so a kill at any instant leaves either the previous checkpoint or the new one, never a torn
file. The launcher gives each run a private folder (0700, removed at its end), so a new flight
starts with an empty map and a restart within one resumes: ``ACTIVETELEOP_STATE_DIR``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import numpy as np

_log = logging.getLogger(__name__)


def path_for(folder: str | Path, vehicle: str) -> Path:
    """The checkpoint of one vehicle's estimator in a run's folder."""
    return Path(folder) / f"estimator-{vehicle}.npz"


def write(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write arrays to path atomically (module docstring)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read(path: Path) -> dict[str, np.ndarray] | None:
    """The arrays of a checkpoint, None when there is none; ValueError for a file that is not
    one (it is left in place for whoever wants to look at it)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{path}: not a readable checkpoint ({exc})") from None


class Checkpointer:
    """Writes the newest state it is offered, on a thread of its own so that the estimator's
    loop never waits for the disk; `written` counts the files, `seconds` their time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.written = 0
        self.seconds = 0.0
        self.failures = 0
        self._latest: dict[str, np.ndarray] | None = None
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="checkpoint", daemon=True)
        self._thread.start()

    def offer(self, arrays: dict[str, np.ndarray]) -> None:
        with self._cond:
            self._latest = arrays
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._latest is None and not self._closed:
                    self._cond.wait()
                arrays, self._latest = self._latest, None
                if arrays is None:
                    return
            t0 = time.perf_counter()
            try:
                write(self.path, arrays)
                self.written += 1
            except OSError as exc:
                self.failures += 1
                if self.failures <= 3:
                    _log.warning("checkpoint not written to %s: %s", self.path, exc)
            self.seconds += time.perf_counter() - t0

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is pending, then stop."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=timeout_s)
