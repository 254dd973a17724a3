"""Output shared by the benchmark commands: the JSON file of table rows."""

from __future__ import annotations

import json
from pathlib import Path


def write_rows(json_path: str | Path | None, rows: list[dict]) -> None:
    """Write the rows as a JSON list to json_path (nothing when it is None) and say so."""
    if json_path is None:
        return
    Path(json_path).write_text(json.dumps(rows, indent=2) + "\n")
    print(f"rows written to {json_path}")
