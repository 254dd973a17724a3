"""`activeteleop bench estimator` at a reduced size: its table, its JSON rows and its check."""

from __future__ import annotations

import json

from activeteleop.tools.bench import estimator


def test_the_bench_prints_both_tables_and_writes_their_rows(tmp_path, capsys):
    path = tmp_path / "rows.json"
    assert estimator.main(json_path=str(path), sizes=[25]) == 0
    out = capsys.readouterr().out
    assert "max |batched - filterpy|" in out and "velocity_input navigation" in out
    rows = json.loads(path.read_text())
    step, *samples = rows
    assert step["n"] == 25 and step["batched_ms"] > 0 and step["filterpy_ms"] > 0
    assert {r["velocity_input"] for r in samples} == {"measured", "navigation"}
    assert all(r["us_per_sample"] > 0 for r in samples)
    diff = float(out.split("max |batched - filterpy| over the timed features: ")[1].split()[0])
    assert diff < 1e-9


def test_bad_sizes_are_refused():
    assert estimator.main(sizes=[0]) == 2
