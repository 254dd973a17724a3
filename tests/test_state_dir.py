"""The run's private folder (services/runtime/state_dir.py): whole-or-nothing files, and the
simulated vehicle that a restart of its process does not move (issue 25)."""

from __future__ import annotations

from activeteleop.services.runtime import state_dir, zenoh_config
from activeteleop.services.uav_sim.service import UavSimSettings, resumed_position


def test_a_state_file_is_written_whole_and_read_back(tmp_path):
    target = state_dir.path("x.json", {zenoh_config.ENV_STATE_DIR: str(tmp_path)})
    assert target == tmp_path / "x.json"
    assert state_dir.path("x.json", {}) is None
    state_dir.write_json(target, {"a": [1, 2]})
    state_dir.write_json(target, {"a": [3]})
    assert state_dir.read_json(target) == {"a": [3]}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]
    (tmp_path / "bad.json").write_text("{not json")
    assert state_dir.read_json(tmp_path / "bad.json") is None
    assert state_dir.read_json(tmp_path / "none.json") is None
    assert state_dir.restarted({zenoh_config.ENV_REPLACES: "1234abcd"})
    assert not state_dir.restarted({})


def test_a_restarted_simulator_keeps_its_vehicle_where_it_was(tmp_path, monkeypatch):
    saved = tmp_path / "uav-sim-uav1.json"
    state_dir.write_json(saved, {"xy": [12.5, -3.0], "stamp_ns": 1})
    s = UavSimSettings(start_x=1.0)
    monkeypatch.delenv(zenoh_config.ENV_REPLACES, raising=False)
    assert resumed_position(s, saved) == s                  # a first start: its settings
    monkeypatch.setenv(zenoh_config.ENV_REPLACES, "1234abcd")
    assert (resumed_position(s, saved).start_x, resumed_position(s, saved).start_y) == (12.5,
                                                                                        -3.0)
    state_dir.write_json(saved, {"xy": ["nan", 0.0]})
    assert resumed_position(s, saved) == s
    assert resumed_position(s, None) == s
