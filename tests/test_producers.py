"""One producer per vehicle and role (services/runtime/producers.py, issue 25): the claims'
keys, who yields to whom, the consumers' source locks; and, on a real Zenoh session, a second
producer refused by the first one's claim."""

from __future__ import annotations

import time

import pytest
import zenoh

from activeteleop.protocol import keys
from activeteleop.services.runtime import producers, zenoh_config
from activeteleop.services.runtime.producers import Claim, SourceLock

STATE = keys.key("uav1", "uav-sim", "state")
INPUT = keys.key("uav1", "operator", "input")


def claim(service="uav-sim", instance="aa", started=100, key=STATE, stack="sim", host="h1"):
    return Claim(key, service, instance, started, stack, host)


def test_a_claims_key_names_the_producer_and_parses_back():
    c = claim(service="mavlink-bridge", instance="1f2e", started=1234, stack="-", host="lab.pc")
    token = c.token_key()
    assert token == f"{STATE}/claim/mavlink-bridge/1f2e/1234/-/lab.pc"
    assert Claim.parse(token) == c
    assert zenoh.KeyExpr(keys.claims_of(STATE)).intersects(zenoh.KeyExpr(token))
    assert zenoh.KeyExpr(keys.all_claims("uav1")).intersects(zenoh.KeyExpr(token))
    assert not zenoh.KeyExpr(keys.all_claims("uav2")).intersects(zenoh.KeyExpr(token))
    cam = claim(key=keys.key("uav1", "uav-sim", "camera/image"))
    assert Claim.parse(cam.token_key()) == cam
    assert not zenoh.KeyExpr(keys.all_liveliness("uav1")).intersects(zenoh.KeyExpr(token))
    for bad in (f"{STATE}/alive/aa", f"{STATE}/claim/x/y/notanumber/s/h", "foo/claim/a/b/1/s/h"):
        with pytest.raises(ValueError):
            Claim.parse(bad)
    with pytest.raises(ValueError, match="host"):
        keys.claim_key(STATE, "uav-sim", "aa", 1, "sim", "a/b")
    assert producers.host_chunk("my host (1)") == "my_host__1_"
    assert c.describe() == "mavlink-bridge (host lab.pc, no stack, instance 1f2e)"


def test_the_older_claim_keeps_the_key_and_a_replaced_instance_does_not_count():
    running = claim(instance="old1", started=100)
    newcomer = claim(service="mavlink-bridge", instance="new1", started=200, stack="-")
    assert producers.conflicts(newcomer, [running, newcomer]) == [running]
    assert producers.conflicts(running, [running, newcomer]) == []        # it stays
    restart = claim(instance="new2", started=300)
    assert producers.conflicts(restart, [running, restart], replaces=["old1"]) == []
    other_key = claim(key=keys.key("uav1", "uav-sim", "gps"), started=50)
    other_vehicle = claim(key=keys.key("uav2", "uav-sim", "state"), started=50)
    assert producers.conflicts(newcomer, [other_key, other_vehicle]) == []
    tie_a, tie_b = claim(instance="a", started=5), claim(instance="b", started=5)
    assert producers.conflicts(tie_b, [tie_a, tie_b]) == [tie_a]
    assert producers.conflicts(tie_a, [tie_a, tie_b]) == []


def test_the_pilots_input_has_one_producer_per_source_name():
    console = claim(service="operator-console", instance="c1", started=1, key=INPUT)
    gamepad = claim(service="input", instance="g1", started=2, key=INPUT)
    second_console = claim(service="operator-console", instance="c2", started=3, key=INPUT)
    assert producers.conflicts(gamepad, [console, gamepad]) == []
    assert producers.conflicts(second_console, [console, gamepad, second_console]) == [console]
    assert keys.source_policy("operator", "vehicle-command") == keys.ANY_SOURCE
    assert keys.source_policy("estimator", "status") == keys.ANY_SOURCE
    assert keys.source_policy("uav-sim", "state") == keys.ONE_SOURCE


def test_a_lock_takes_one_producer_and_a_restart_after_a_silence():
    lock = SourceLock(switch_after_s=1.0)
    assert lock.admit("uav-sim", "a1", 0.0) is None
    assert lock.admit("uav-sim", "a1", 0.5) is None
    drop = lock.admit("mavlink-bridge", "b1", 0.6)
    assert drop == "from mavlink-bridge/b1: locked on uav-sim/a1 (another producer)"
    assert lock.admit("uav-sim", "a2", 1.2) == "from uav-sim/a2: locked on uav-sim/a1"
    assert lock.admit("mavlink-bridge", "b1", 5.0) is not None    # never another service
    assert lock.admit("uav-sim", "a2", 5.0) is None                # a1 silent since 0.5 s
    assert lock.locked() == ("uav-sim", "a2") and lock.switches == 1
    assert lock.admit("uav-sim", "a1", 5.1) is not None            # the old one back: no


def test_interleaved_producers_never_take_the_lock_from_the_live_one():
    lock = SourceLock(switch_after_s=1.0)
    taken = [lock.admit(src, inst, t * 0.005) is None
             for t in range(2000) for src, inst in (("uav-sim", "a"), ("uav-sim", "b"))]
    assert taken[0::2] == [True] * 2000 and taken[1::2] == [False] * 2000


def test_per_source_and_any_locks():
    per = SourceLock(keys.PER_SOURCE)
    assert per.admit("operator-console", "c1", 0) is None
    assert per.admit("input", "g1", 0) is None
    assert per.admit("operator-console", "c2", 0.1) is not None
    assert per.locked("input") == ("input", "g1")
    anyone = SourceLock(keys.ANY_SOURCE)
    assert all(anyone.admit(f"tool{i}", str(i), 0) is None for i in range(5))
    with pytest.raises(ValueError):
        SourceLock("first-come")


def test_settle_waits_for_the_peer_count_to_stop_changing():
    t = [0.0]
    counts = iter([1, 1, 2, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3, 3])

    def sleep(dt):
        t[0] += dt

    got = producers.settle(lambda: next(counts), settle_s=0.1, poll_s=0.02,
                           clock=lambda: t[0], sleep=sleep)
    assert got == 3 and 0.13 <= t[0] <= 0.17
    t[0] = 0.0
    waited = producers.settle(lambda: 0, settle_s=0.1, max_s=1.0, min_peers=1, poll_s=0.02,
                              clock=lambda: t[0], sleep=sleep)
    assert waited == 0 and t[0] >= 1.0          # nobody came: it gave up at max_s


@pytest.fixture
def two_sessions(tmp_path):
    endpoint = zenoh_config.unix_endpoint(tmp_path / "a.sock")
    a = zenoh.open(zenoh_config.peer_config(listen=[endpoint]))
    b = zenoh.open(zenoh_config.peer_config(connect=[endpoint]))
    try:
        producers.settle(lambda: len(list(b.info.peers_zid())), settle_s=0.1, min_peers=1)
        yield a, b
    finally:
        b.close()
        a.close()


def test_a_second_producer_on_the_bus_is_refused_and_its_claim_withdrawn(two_sessions):
    a, b = two_sessions
    running = claim(instance="run1", started=100)
    token = producers.claim_producer(a, running)
    time.sleep(0.2)                 # a running producer's claim has reached its peers
    newcomer = claim(service="mavlink-bridge", instance="new1", started=200, stack="-")
    with pytest.raises(producers.ProducerConflictError) as refused:
        producers.claim_producer(b, newcomer)
    assert str(refused.value) == (
        "uav1's uav-sim/state is already produced by uav-sim (host h1, stack sim, instance "
        "run1): not starting a second producer (one source per vehicle; stop that one first)")
    assert _claims_seen_by(a, until=[running.token_key()]) == [running.token_key()]
    restart = claim(instance="run2", started=300)
    token.undeclare()               # killed: its token can outlive it for a moment,
    producers.claim_producer(b, restart, replaces=["run1"]).undeclare()   # not for its restart
    assert _claims_seen_by(b, until=[]) == []
    producers.claim_producer(b, newcomer).undeclare()      # the key is free for anyone now


def _claims_seen_by(session, until, timeout_s=3.0) -> list[str]:
    """The claims of STATE that session sees, asked again until they are `until` (undeclared
    tokens take a moment to leave the other peer's view) or timeout_s has passed."""
    deadline = time.monotonic() + timeout_s
    while True:
        seen = sorted(str(r.ok.key_expr)
                      for r in session.liveliness().get(keys.claims_of(STATE), timeout=0.3))
        if seen == sorted(until) or time.monotonic() > deadline:
            return seen
        time.sleep(0.05)
