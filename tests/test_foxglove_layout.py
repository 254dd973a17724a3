"""The committed Foxglove layout (deploy/foxglove) against its generator and the bus."""

from __future__ import annotations

import json

import pytest

from activeteleop.protocol import codec, keys
from activeteleop.services.viz.scene import FoxgloveScene
from activeteleop.tools.dev import foxglove_layout as fl_tool


def test_the_committed_layout_is_what_the_generator_writes():
    assert fl_tool.LAYOUT_FILE.read_text() == fl_tool.layout_text(), (
        "deploy/foxglove/activeteleop-layout.json is out of date: "
        "python -m activeteleop.tools.dev.foxglove_layout")
    assert fl_tool.main(["--check"]) == 0


def test_the_generator_is_deterministic(tmp_path):
    out = tmp_path / "layout.json"
    assert fl_tool.main(["--out", str(out)]) == 0
    first = out.read_text()
    assert fl_tool.main(["--out", str(out)]) == 0
    assert out.read_text() == first == fl_tool.layout_text()
    assert first.endswith("}\n") and json.loads(first)["playbackConfig"] == {"speed": 1.0}
    out.write_text(first.replace("uav1", "uav2"))
    assert fl_tool.main(["--check", "--out", str(out)]) == 1


def test_every_topic_of_the_layout_is_produced_by_the_recorder_or_viz():
    data = json.loads(fl_tool.LAYOUT_FILE.read_text())
    scene_topics = set(FoxgloveScene(fl_tool.VEHICLE).topics.values())
    bus_keys = {keys.key(fl_tool.VEHICLE, s, t) for s, t in codec.TOPIC_TYPES}
    topics = set()
    for what, ref in fl_tool.references(data):
        topics.add(ref if what == "topic" else fl_tool.parse_message_path(ref)[0])
    assert topics <= scene_topics | bus_keys, topics - scene_topics - bus_keys
    assert fl_tool.problems(data) == []
    # what the issue asks for is there
    refs = {ref for _, ref in fl_tool.references(data)}
    assert {"/tf", "/uav1/scene", "/uav1/camera/image", "/uav1/camera/calibration"} <= refs
    assert {"activeteleop/v1/uav1/estimator/force.f_a_n.x",
            "activeteleop/v1/uav1/estimator/force.f_a_n.y",
            "/uav1/estimation.chi_tot_per_m", "/uav1/estimation.map_rmse_m",
            '"activeteleop/v1/uav1/uav-sim/state".velocity_mps.x',
            '"activeteleop/v1/uav1/uav-sim/state".velocity_mps.y',
            "activeteleop/v1/uav1/master/state.f_m[0]",
            "activeteleop/v1/uav1/master/state.f_m[1]"} <= refs


def test_the_panels_are_there_in_the_format_foxglove_and_lichtblick_import():
    data = json.loads(fl_tool.LAYOUT_FILE.read_text())
    # Lichtblick refused the typed format: "missing or invalid fields: configById,
    # globalVariables, playbackConfig" and "Unknown panel type: ThreeDee"
    assert set(data) == {"configById", "globalVariables", "userNodes", "playbackConfig",
                         "layout"}
    assert fl_tool.format_problems(data) == []
    ids = fl_tool.panel_ids(data["layout"])
    assert sorted(i.split("!")[0] for i in ids) == ["3D", "Image", "Plot", "Plot", "Plot",
                                                     "Plot"]
    assert sorted(ids) == sorted(data["configById"])
    three_d = data["configById"]["3D!scene"]
    assert three_d["followTf"] == "uav1" and three_d["fixedFrame"] == "world"
    assert three_d["layers"]["grid"]["layerId"] == "foxglove.Grid"
    assert three_d["foxglovePanelTitle"] == "Scene"
    image = data["configById"]["Image!camera"]["imageMode"]
    assert image == {"imageTopic": "/uav1/camera/image",
                     "calibrationTopic": "/uav1/camera/calibration"}
    # the top row is the 3D panel and the camera, 2 : 1; below them the four plots
    top = data["layout"]["first"]
    assert (top["first"], top["second"], top["splitPercentage"]) == (
        "3D!scene", "Image!camera", 66.667)
    assert data["layout"]["direction"] == "column" and data["layout"]["splitPercentage"] == 60


def test_what_lichtblick_1_28_needs_to_show_every_panel():
    """From a run of a Lichtblick 1.28.1 build on a recording (docs/recording.md): it reads its
    own title key, never redraws a plot with a following window over a preloaded file, and
    advises preloading the transforms of a 3D or Image panel."""
    configs = fl_tool.layout_dict()["configById"]
    for panel_id, config in configs.items():
        assert config["lichtblickPanelTitle"] == config["foxglovePanelTitle"], panel_id
        if panel_id.startswith("Plot!"):
            assert "followingViewWidth" not in config, panel_id
        if panel_id.split("!")[0] in ("3D", "Image"):
            assert config["scene"]["transforms"]["enablePreloading"] is True, panel_id


@pytest.mark.parametrize(("mutate", "why"), [
    (lambda d: d.pop("configById"), "missing field 'configById'"),
    (lambda d: d.pop("playbackConfig"), "missing field 'playbackConfig'"),
    (lambda d: d["configById"].pop("Image!camera"), "panel 'Image!camera' has no config"),
    (lambda d: d["layout"]["first"].update(first="ThreeDee!scene"), "unknown panel type"),
    (lambda d: d["layout"].update(direction="diagonal"), "direction row or column"),
    (lambda d: d["layout"].update(splitPercentage=100), "splitPercentage must be in (0, 100)"),
    (lambda d: d["configById"].update({"Plot!orphan": {}}), "'Plot!orphan' is not in the layout"),
])
def test_a_layout_the_import_would_refuse_is_a_problem(mutate, why):
    data = json.loads(fl_tool.LAYOUT_FILE.read_text())
    mutate(data)
    assert any(why in p for p in fl_tool.format_problems(data)), fl_tool.format_problems(data)


@pytest.mark.parametrize(("path", "topic", "parts"), [
    ("/uav1/estimation.chi_tot_per_m", "/uav1/estimation", [("chi_tot_per_m", None)]),
    ("activeteleop/v1/uav1/master/state.f_m[1]", "activeteleop/v1/uav1/master/state",
     [("f_m", 1)]),
    ('"activeteleop/v1/uav1/uav-sim/state".velocity_mps.x',
     "activeteleop/v1/uav1/uav-sim/state", [("velocity_mps", None), ("x", None)]),
    ('"a \\"b\\"".c', 'a "b"', [("c", None)]),
])
def test_message_paths_parse(path, topic, parts):
    assert fl_tool.parse_message_path(path) == (topic, parts)


def test_topics_are_quoted_only_when_an_older_foxglove_could_not_parse_them():
    assert fl_tool.quote_topic("/uav1/scene") == "/uav1/scene"
    assert fl_tool.quote_topic("activeteleop/v1/uav1/estimator/force") == (
        "activeteleop/v1/uav1/estimator/force")
    assert fl_tool.quote_topic("activeteleop/v1/uav1/uav-sim/state") == (
        '"activeteleop/v1/uav1/uav-sim/state"')
    assert fl_tool.quote_topic('a"b') == '"a\\"b"'


@pytest.mark.parametrize(("path", "why"), [
    ("activeteleop/v1/uav1/estimator/force.f_a_n.z", "no field z"),
    ("activeteleop/v1/uav1/estimator/force.f_a_n", "is a message"),
    ("activeteleop/v1/uav1/master/state.f_m", "is repeated"),
    ("activeteleop/v1/uav1/estimator/force.f_a_n[0].x", "is not repeated"),
    ("/uav1/estimation.chi", "no field chi"),
    ("/uav1/estimation.timestamp", "not a number"),
    ("activeteleop/v1/uav1/estimator/forces.x", "produced by neither"),
    ("/uav2/scene.entities", "produced by neither"),
])
def test_a_drifted_reference_is_a_problem(path, why):
    data = {"content": {"config": {"paths": [{"value": path}]}}}
    found = fl_tool.problems(data)
    assert len(found) == 1 and why in found[0], found
