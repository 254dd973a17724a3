"""The figures `activeteleop demo netns` reads from its probes' logs (tools/hosts/demo.py):
pure functions on hand-made samples. The real run is in test_netns_deployment.py."""

from __future__ import annotations

from activeteleop.tools.hosts import demo as d


def _s(t: float, **fields) -> dict:
    return {"t": int(t * 1e9), "key": "uav-sim/state", "stamp": 0, "source": "x", **fields}


def test_first_time_waits_for_a_condition_that_then_holds():
    samples = [_s(10.0, v=[1.0, 0.0]), _s(10.2, v=[0.01, 0.0]), _s(10.3, v=[0.5, 0.0]),
               *[_s(10.4 + 0.01 * k, v=[0.01, 0.0]) for k in range(25)]]
    # 10.2 is below 0.05 m/s but 10.3 is not: the hover starts at 10.4
    assert d.first_time(samples, 10.0, lambda s: d.speed(s) < d.HOVER_MPS) == 0.4
    assert d.first_time(samples, 10.0, lambda s: d.speed(s) > 5.0) is None
    assert d.first_time(samples, 11.0, lambda s: True) is None       # nothing after 11 s


def test_rates_and_percentiles_of_a_window():
    samples = [_s(1.0 + 0.01 * k) for k in range(200)]                # 100 Hz for 2 s
    assert d.rate_hz(samples, 1.0, 2.0) == 101.0                       # both ends inside
    assert d.percentiles([]) == {"n": 0, "p50": None, "p99": None}
    p = d.percentiles([float(k) for k in range(101)])
    assert (p["n"], p["p50"], p["p99"]) == (101, 50.0, 99.0)


def test_the_rogue_table_counts_deliveries_by_attempt_and_keeps_the_stolen_key_apart():
    rogues = [
        {"kind": "vision", "from": "ground", "opened": True, "sent": 40,
         "received": {"uav-sim/camera/image": 0}},
        {"kind": "vision", "from": "vehicle", "opened": True, "sent": 40,
         "received": {"uav-sim/camera/image": 0}},
        {"kind": "plain", "from": "ground", "opened": False, "sent": 0, "received": {}},
        {"kind": "ground-local", "from": "vehicle", "opened": True, "sent": 40,
         "received": {"uav-sim/camera/image": 0, "uav-sim/state": 9}},
    ]
    at_vehicle = [{"source": "rogue-vision@vehicle"}, {"source": "rogue-ground-local@vehicle"},
                  {"source": "rogue-ground-local@vehicle"}, {"source": "master"}]
    table = d.rogue_table(rogues, at_vehicle)
    assert table["attempts"] == 3 and table["sessions_opened"] == 2
    assert table["commands_sent"] == 80 and table["commands_delivered"] == 1
    by = {(r["kind"], r["from"]): r["delivered"] for r in table["by_attempt"]}
    assert by[("vision", "vehicle")] == 1 and by[("vision", "ground")] == 0
    assert table["stolen_ground_key"]["delivered"] == 2
    assert table["samples_read"] == 0                 # the stolen key's reads are its own


def test_the_autopilot_is_judged_only_while_the_unauthorised_rogues_tried():
    rogues = [{"kind": "vision", "window": (10.0, 12.0)},
              {"kind": "ground-local", "window": (12.5, 14.0)}]
    statuses = [
        {"t": int(11e9), "armed": False, "mode": "AUTO.LOITER", "event": ""},
        {"t": int(13e9), "armed": True, "mode": "AUTO.LOITER", "event": "operator: ARM"},
        {"t": int(20e9), "armed": True, "mode": "OFFBOARD", "event": "mode -> OFFBOARD"},
        {"t": int(31e9), "armed": True, "mode": "AUTO.LOITER", "event": "link to the ground lost"},
    ]
    out = d.autopilot_summary(statuses, rogues, cut=(25.0, 28.0))
    assert out["armed_while_rogues_tried"] is False      # the stolen key armed it, later
    assert out["statuses_while_rogues_tried"] == 1
    assert out["mode_before_cut"] == "OFFBOARD" and out["mode_after_link_back"] == "AUTO.LOITER"
    assert out["events"] == ["operator: ARM", "mode -> OFFBOARD", "link to the ground lost"]
