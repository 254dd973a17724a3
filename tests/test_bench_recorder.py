"""The recorder benchmark (tools.bench.recorder): loss counting, and a short run end to end.

No timing or loss threshold is asserted here: those are the benchmark's output
(docs/benchmarks.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from activeteleop.protocol import codec, keys
from activeteleop.tools.bench import recorder as bench


def test_count_losses_finds_known_gaps_duplicates_and_strays():
    # published 0..9; 4, 7 and 8 never arrive; 5 twice; 12 was never published; 3 arrives late
    c = bench.count_losses(10, [0, 1, 2, 5, 5, 6, 9, 3, 12])
    assert (c.published, c.recorded, c.lost) == (10, 7, 3)
    assert c.lost_pct == pytest.approx(30.0)
    assert c.first_missing == (4, 7, 8)
    assert (c.gaps, c.max_gap) == (2, 2)
    assert (c.duplicates, c.out_of_range, c.out_of_order) == (1, 1, 1)


def test_count_losses_edges():
    assert bench.count_losses(0, []).lost == 0
    none = bench.count_losses(5, [])
    assert (none.recorded, none.lost, none.gaps, none.max_gap) == (0, 5, 1, 5)
    ends = bench.count_losses(6, [2, 3])          # both ends missing
    assert (ends.lost, ends.gaps, ends.max_gap, ends.first_missing) == (4, 2, 2, (0, 1, 4, 5))
    full = bench.count_losses(4, [3, 2, 1, 0])    # all there, reversed
    assert (full.lost, full.gaps, full.out_of_order) == (0, 0, 3)
    with pytest.raises(ValueError):
        bench.count_losses(-1, [])


def test_count_losses_matches_a_naive_count_on_random_subsets():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(0, 60))
        kept = [s for s in range(n) if rng.random() < 0.8]
        seqs = kept + [int(s) for s in rng.choice(kept, size=min(3, len(kept)))] if kept else []
        c = bench.count_losses(n, rng.permutation(seqs).tolist() if seqs else [])
        missing = [s for s in range(n) if s not in set(kept)]
        runs = sum(1 for i, s in enumerate(missing) if i == 0 or missing[i - 1] != s - 1)
        assert c.recorded == len(set(kept)) and c.lost == len(missing)
        assert c.recorded + c.lost == c.published == n
        assert c.gaps == runs and c.duplicates == len(seqs) - len(kept)


def test_traffic_builds_a_valid_message_for_every_key():
    traffic = bench.Traffic(64, 48)
    for spec in bench.RATES:
        stamper = codec.HeaderStamper("bench")
        msg = traffic.message(spec, stamper.header(1_700_000_000_000_000_000), 0.5)
        assert isinstance(msg, codec.message_type_for_key(bench.spec_key(spec)))
        codec.encode(msg)   # validates: raises if invalid
    groups = bench.publisher_groups(bench.RATES)
    assert set(groups) == {"uav-sim", "vision", "estimator", "master"}
    assert sorted(s for g in groups.values() for s in g) == sorted(bench.RATES)
    assert bench.publisher_groups(bench.RATES, one_process=True) == {"all": bench.RATES}
    a, b = traffic.image(), traffic.image()
    assert a.shape == (48, 64, 3) and not np.array_equal(a, b)   # every frame differs


def test_cli_has_the_target():
    from activeteleop.cli import build_parser

    args = build_parser().parse_args(["bench", "recorder", "--json", "x.json",
                                      "--duration", "2"])
    assert (args.target, args.json, args.duration) == ("recorder", "x.json", 2.0)


def test_short_run_end_to_end(tmp_path, capsys):
    rates = dict(bench.RATES, **{"master/state": 200.0})   # every key, a lighter load
    out = tmp_path / "rows.json"
    assert bench.main(json_path=str(out), duration_s=2.0, width=160, height=120, rates=rates,
                      progress=False) == 0
    printed = capsys.readouterr().out
    assert "uav-sim/camera/image" in printed and "target lost" in printed

    rows = json.loads(out.read_text())
    per_key, total = rows[:-1], rows[-1]
    assert {r["key"] for r in per_key} == {bench.spec_key(s) for s in rates}
    for r in per_key:
        assert r["row"] == "key" and r["published"] > 0
        assert r["recorded"] > 0, f"{r['spec']} never reached the file"
        assert r["published"] == r["recorded"] + r["lost"]
        assert r["corrupt"] == 0 and r["out_of_range"] == 0
        assert r["payload_bytes"] > 0
    assert total["row"] == "total"
    assert total["published"] == total["recorded"] + total["lost"]
    assert total["published"] == sum(r["published"] for r in per_key)
    assert total["keys_recorded"] == total["keys_published"] == len(rates)
    # the recorder's own status is in the file but is no published key
    assert keys.key(bench.VEHICLE, "recorder", "status") in total["other_channels"]
    for field in ("payload_mb_per_s", "file_bytes", "compression_ratio", "recorder_cpu_pct",
                  "recorder_finish_s", "image_hz", "replay_inputs_per_s", "read_messages_per_s",
                  "read_mb_per_s", "publisher_cpu_pct"):
        assert total[field] > 0, field
    assert total["read_complete"] is True
    # offline replay fed the estimator every recorded input of the four input kinds
    kinds = {"bearings": "vision/bearings", "velocity": "uav-sim/velocity",
             "gps": "uav-sim/gps", "command": "master/command"}
    recorded = {r["spec"]: r["recorded"] for r in per_key}
    assert total["replay_inputs_by_kind"] == {k: recorded[s] for k, s in kinds.items()}
    assert total["replay_frames"] == recorded["vision/bearings"]


def test_recorded_path_takes_the_file_the_recorder_names(tmp_path):
    asked, other = tmp_path / "bench.mcap", tmp_path / "bench.1.mcap"
    other.write_bytes(b"x")
    line = f"recorder: 3 bus messages + 0 Foxglove messages, 9 payload bytes -> {other}"
    assert bench.recorded_path(f"noise\n{line}\n", asked) == other
    assert bench.recorded_path("", asked) == asked
    rotated = f"recorder: 3 messages -> {tmp_path / 'b-0000.mcap'}, {tmp_path / 'b-0001.mcap'}"
    assert bench.recorded_path(rotated, asked) == asked
