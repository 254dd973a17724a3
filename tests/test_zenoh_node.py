"""The real-time loop of the service shells, and their settings files."""

from __future__ import annotations

import re
import time

from activeteleop.services.runtime.zenoh_node import Periodic


def test_periodic_reports_the_deadlines_a_late_wake_up_skipped():
    loop = Periodic(1000.0)
    loop.wait()
    assert loop.skipped == 0
    time.sleep(0.006)
    loop.wait()
    assert loop.skipped >= 4 and loop.overruns == 1
    loop.wait()
    assert loop.skipped == 0 and loop.ticks == 3


def test_arrival_refuses_future_and_stale_stamps():
    from activeteleop.services.runtime.zenoh_node import FUTURE_TOLERANCE_S, arrival_verdict

    now = 1_700_000_000_000_000_000
    assert arrival_verdict(now - 10_000_000, now, max_age_s=0.2) is None
    assert arrival_verdict(now + int(0.1e9), now, max_age_s=0.2) is None  # small clock offset
    ahead = arrival_verdict(now + int((FUTURE_TOLERANCE_S + 3600) * 1e9), now, None)
    assert ahead is not None and ahead[0] == "future"
    old = arrival_verdict(now - int(0.3e9), now, max_age_s=0.2)
    assert old is not None and old[0] == "stale"
    assert arrival_verdict(now - int(30e9), now, max_age_s=None) is None


def test_refused_messages_are_logged_at_a_limited_rate_with_their_count(caplog):
    import logging

    import numpy as np
    import zenoh

    from activeteleop.protocol import keys, messages
    from activeteleop.services.runtime import zenoh_config
    from activeteleop.services.runtime.zenoh_node import Publisher

    now = [100.0]
    session = zenoh.open(zenoh_config.peer_config(listen=zenoh_config.LOOPBACK_LISTEN))
    try:
        pub = Publisher(session, keys.key("uav1", "estimator", "force"), "estimator",
                        log_interval_s=5.0, clock=lambda: now[0])

        def put(f_a) -> bool:
            return pub.put(messages.assistive_force(pub.header(1), f_a, np.zeros(2), 1))

        caplog.set_level(logging.WARNING, logger="activeteleop.services.runtime.zenoh_node")
        for t in (100.0, 101.0, 104.9, 105.0, 105.1, 120.0):
            now[0] = t
            assert not put([np.nan, 0.0])
        assert put([0.1, 0.0])
        lines = [r.getMessage() for r in caplog.records]
        assert len(lines) == 3 and pub.refused == 6 and pub.sent == 1
        line = re.compile(r"dropped (\d+) payload\(s\) on activeteleop/v1/uav1/estimator/"
                          r"force since the last report; last: refused "
                          r"\(activeteleop\.v1\.AssistiveForce: non-finite f_a_n\)")
        counts = [int(line.fullmatch(text).group(1)) for text in lines]
        assert counts == [1, 3, 2]  # at 100, 105 (101, 104.9, 105) and 120 (105.1, 120)
        assert pub.refusals.by_kind() == {"refused": 6}
    finally:
        session.close()


def test_min_interval_takes_one_sample_per_interval_and_skips_the_rest(monkeypatch):
    """A 200 Hz topic read at most every 50 ms: the samples in between are not decoded (a
    garbage one in between is not even counted as a drop)."""
    import threading

    import zenoh

    from activeteleop.protocol import codec, keys, messages
    from activeteleop.protocol.generated import messages_pb2 as pb
    from activeteleop.services.runtime.zenoh_node import ZenohNode

    session = _joined_session(monkeypatch)
    zn = ZenohNode("group", vehicle=keys.FLEET, install_signals=False)
    got: list[int] = []
    lock = threading.Lock()

    def handler(msg) -> None:
        with lock:
            got.append(msg.header.seq)

    try:
        zn.subscribe("uav-sim", "state", handler, vehicle="uav2", min_interval_s=0.05)
        key = keys.key("uav2", "uav-sim", "state")
        pub = session.declare_publisher(key)
        stamper = codec.HeaderStamper("uav-sim")
        encoding = zenoh.Encoding(codec.encoding(pb.UavState))
        time.sleep(0.5)                      # the two sessions meet
        t0 = time.monotonic()
        sent = 0
        while time.monotonic() - t0 < 0.5:
            msg = messages.uav_state(stamper.header(time.time_ns()), [sent, 0], [0, 0], 32.0,
                                     hovering=True)
            pub.put(codec.encode(msg), encoding=encoding)
            if sent % 3 == 1:
                pub.put(b"\xff garbage", encoding=encoding)
            sent += 1
            time.sleep(0.005)
        time.sleep(0.2)
        with lock:
            taken = list(got)
        assert sent >= 60 and 5 <= len(taken) <= 13, (sent, len(taken))
        # the garbage follows a good sample by 0 ms: skipped undecoded, unless that good one
        # was itself skipped just before its slot opened
        assert zn.drops.count() <= 2
    finally:
        zn.close()
        session.close()


def test_a_subscription_of_every_vehicle_checks_each_key_and_names_its_vehicle(monkeypatch):
    """ANY_VEHICLE: the handler gets (message, vehicle); garbage, a wrong encoding and a
    future stamp are dropped and counted under their own vehicle's key."""
    import threading

    import zenoh

    from activeteleop.protocol import codec, keys, messages
    from activeteleop.protocol.generated import messages_pb2 as pb
    from activeteleop.services.runtime.zenoh_node import ANY_VEHICLE, ZenohNode

    session = _joined_session(monkeypatch)
    zn = ZenohNode("map", vehicle=keys.FLEET, install_signals=False)
    got: list[tuple[str, int]] = []
    lock = threading.Lock()

    def handler(msg, vehicle) -> None:
        with lock:
            got.append((vehicle, msg.features_in_view))

    try:
        zn.subscribe("estimator", "force", handler, vehicle=ANY_VEHICLE)
        encoding = zenoh.Encoding(codec.encoding(pb.AssistiveForce))
        pubs = {v: session.declare_publisher(keys.key(v, "estimator", "force"))
                for v in ("uav1", "uav2", "uav3", "uav4")}
        other = session.declare_publisher(keys.key("uav1", "estimator", "map"))
        stamper = codec.HeaderStamper("estimator")
        time.sleep(0.5)                      # the two sessions meet

        def force(stamp_ns: int, n: int) -> bytes:
            return codec.encode(messages.assistive_force(stamper.header(stamp_ns), [0, 0],
                                                         [0, 0], n))

        now = time.time_ns()
        pubs["uav1"].put(force(now, 1), encoding=encoding)
        pubs["uav2"].put(b"\x0a\xff garbage", encoding=encoding)
        pubs["uav3"].put(force(now, 3), encoding=zenoh.Encoding("x/y"))
        pubs["uav4"].put(force(now + 5_000_000_000, 4), encoding=encoding)
        pubs["uav2"].put(force(now, 2), encoding=encoding)
        other.put(b"not a force, not decoded")
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and zn.drops.count() < 3:
            time.sleep(0.05)
        time.sleep(0.1)
        with lock:
            assert sorted(got) == [("uav1", 1), ("uav2", 2)]
        assert zn.drops.by_key() == {keys.key(v, "estimator", "force"): 1
                                     for v in ("uav2", "uav3", "uav4")}
        assert set(zn.drops.by_kind()) == {"decode", "type", "future"}
    finally:
        zn.close()
        session.close()


def _joined_session(monkeypatch):
    """A Zenoh session of the test on loopback, and the environment that makes a ZenohNode
    made afterwards in this process join it."""
    import zenoh

    from activeteleop.services.runtime import zenoh_config

    endpoint = f"tcp/127.0.0.1:{zenoh_config.free_port()}"
    session = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    monkeypatch.setenv(zenoh_config.ENV_CONNECT, endpoint)
    monkeypatch.setenv(zenoh_config.ENV_LISTEN, "tcp/127.0.0.1:0")
    for name in (zenoh_config.ENV_ROUTER, zenoh_config.ENV_ROLE, zenoh_config.ENV_CONFIG):
        monkeypatch.delenv(name, raising=False)
    return session
