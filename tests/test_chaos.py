"""The fault campaign (`activeteleop chaos`, tools/chaos): its seeded schedule, its figures,
and a short campaign against the real sim stack that meets every goal (issue 25)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from activeteleop import deploy
from activeteleop.tools.chaos import metrics
from activeteleop.tools.chaos.campaign import run_campaign, summarise
from activeteleop.tools.chaos.schedule import schedule
from activeteleop.tools.launcher.stack import load_stack

SERVICES = ["uav-sim", "recorder", "vision", "estimator", "master"]


def test_a_seed_gives_one_campaign_every_service_killed_once_before_twice():
    a = schedule(4, 200.0, 7, SERVICES)
    assert a == schedule(4, 200.0, 7, SERVICES) and a != schedule(5, 200.0, 7, SERVICES)
    kills = [f.target for f in a if f.kind == "kill"]
    assert len(kills) == 7 and len(set(kills)) == 5
    assert sorted(f.kind for f in a).count("garbage") == 2
    assert {"producer", "join"} <= {f.kind for f in a}
    times = [f.t_s for f in a]
    assert times == sorted(times) and min(np.diff(times)) >= 7.0
    assert times[0] >= 5.0 and times[-1] <= 200.0 - 8.0
    with pytest.raises(ValueError, match="need"):
        schedule(1, 30.0, 5, SERVICES)


def test_the_figures_of_a_campaign():
    assert metrics.kept_fraction([1, 2, 3, 4], [2, 3, 4, 9]) == (3, 4)
    states = [(0.0, False), (1.2, False), (1.55, True), (2.0, True)]
    assert metrics.time_to_hover(1.0, states) == pytest.approx(0.55)
    assert metrics.time_to_hover(3.0, states) is None
    done = [{"kind": "kill", "target": "master", "time_to_hover_s": 0.5},
            {"kind": "kill", "target": "estimator", "map_kept": 99, "map_had": 100},
            {"kind": "producer", "refused": True}, {"kind": "join", "refused": False},
            {"kind": "join", "skipped": "not root"}]
    s = summarise(done, {"master": 1, "estimator": 1}, [], True, ["estimator.log: Boom"])
    assert (s["kills"], s["restarts"], s["max_time_to_hover_s"]) == (2, 2, 0.5)
    assert s["map_features_kept_fraction"] == 0.99
    assert (s["intrusions_tried"], s["intrusions_refused"]) == (2, 1)
    assert s["goals"] == {"map_features_kept_fraction >= 0.99": True, "exceptions = 0": False,
                          "every intrusion refused": False, "hover within 1 s": True,
                          "recording readable": True}
    lost = summarise([{"kind": "kill", "target": "master", "time_to_hover_s": None}], {}, [],
                     True, [])
    assert lost["max_time_to_hover_s"] is None and lost["kills"] == 1


def test_tracebacks_in_the_service_logs_are_found(tmp_path):
    (tmp_path / "vision.log").write_text(
        "ok\nTraceback (most recent call last):\n  File \"x\", line 1\nValueError: bad\n")
    (tmp_path / "master.log").write_text("all fine\n")
    assert metrics.tracebacks(tmp_path) == ["vision.log: ValueError: bad"]


def _seed_killing(first: list[str], kills: int, duration_s: float) -> int:
    """The first seed whose campaign against the sim stack kills these services."""
    services = list(load_stack(deploy.stack_path("sim")).order)
    for seed in range(1000):
        targets = [f.target for f in schedule(seed, duration_s, kills, services)
                   if f.kind == "kill"]
        if sorted(targets) == sorted(first):
            return seed
    raise AssertionError("no seed kills those")


@pytest.mark.slow
def test_a_short_campaign_against_the_sim_stack_meets_every_goal(tmp_path):
    duration = 46.0
    seed = _seed_killing(["estimator", "master"], 2, duration)
    s = run_campaign("sim", duration, 2, seed, tmp_path)
    assert json.loads((tmp_path / "summary.json").read_text())["kills"] == 2
    assert (tmp_path / "chaos_timeline.png").stat().st_size > 10_000
    assert s["restarts"] >= 2 and s["kills"] == 2
    assert s["map_features_before_kills"] > 0
    assert s["goals"] == dict.fromkeys(s["goals"], True), s
    assert s["intrusions_tried"] == 2 and s["garbage_put"] > 100
    assert s["recording_parts"] >= 1 and s["recording_readable"]
