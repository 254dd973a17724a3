"""services.estimator.input_buffer: inputs arriving in any order are fed in stamp order."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import examples

from activeteleop.services.estimator.input_buffer import InputBuffer

MS = 1_000_000


def _stream(n_frames: int = 6):
    """Velocity every 5 ms, GPS every 50 ms, a frame every 33 ms, in stamp order."""
    items = []
    for k in range(0, 200):
        items.append(("v", 5 * MS * k, np.array([float(k), 0.0, 0.0])))
        if k % 10 == 0:
            items.append(("gps", 5 * MS * k, np.array([0.0, float(k), 32.0])))
    for f in range(1, n_frames + 1):
        items.append(("frame", 33 * MS * f, f"frame{f}"))
    items.sort(key=lambda it: (it[1], it[0] == "frame"))
    return items


def _feed(buf: InputBuffer, items, now: float = 0.0):
    out = []
    for kind, stamp, value in items:
        if kind == "frame":
            buf.add_frame(stamp, value, now)
        else:
            buf.add_sample(kind, stamp, value)
        out += buf.release(now)
    return out


def _flat(releases):
    return [(r.stamp_ns, [(s, k, v.tolist()) for s, k, v in r.samples]) for r in releases]


def test_a_frame_waits_for_a_later_velocity_sample_then_takes_every_earlier_sample():
    buf = InputBuffer(max_wait_s=1.0)
    buf.add_sample("v", 10 * MS, np.zeros(3))
    buf.add_frame(20 * MS, "f", arrival_s=0.0)
    assert buf.release(0.0) == []                     # velocity up to 20 ms not all in yet
    buf.add_sample("gps", 20 * MS, np.ones(3))
    buf.add_sample("v", 20 * MS, np.zeros(3))
    assert buf.release(0.0) == []                     # a sample stamped T may still come
    buf.add_sample("v", 25 * MS, np.zeros(3))
    (r,) = buf.release(0.0)
    assert r.stamp_ns == 20 * MS and not r.timed_out
    assert [(s, k) for s, k, _ in r.samples] == [(10 * MS, "v"), (20 * MS, "v"),
                                                 (20 * MS, "gps")]   # velocity first at a tie
    assert buf.pending_frames == 0 and buf.timed_out == 0


def test_a_stalled_telemetry_stream_releases_the_frame_after_max_wait():
    buf = InputBuffer(max_wait_s=0.05)
    buf.add_sample("v", 10 * MS, np.zeros(3))
    buf.add_frame(20 * MS, "f", arrival_s=1.0)
    assert buf.next_deadline() == pytest.approx(1.05)
    assert buf.release(1.049) == []
    (r,) = buf.release(1.05)
    assert r.timed_out and buf.timed_out == 1 and len(r.samples) == 1
    buf.add_sample("v", 15 * MS, np.zeros(3))          # arrives after its frame: late
    assert buf.late_samples == 1 and buf.late_by_kind == {"v": 1}


def test_frames_stamped_before_a_released_one_are_skipped():
    buf = InputBuffer(max_wait_s=0.0)
    buf.add_frame(50 * MS, "late", 0.0)
    assert [r.message for r in buf.release(0.0)] == ["late"]
    buf.add_frame(40 * MS, "older", 0.0)
    buf.add_frame(50 * MS, "again", 0.0)
    assert buf.release(0.0) == [] and buf.skipped == 2


def test_the_buffer_is_bounded():
    buf = InputBuffer(max_samples=3)
    for k in range(5):
        buf.add_sample("v", k, np.zeros(3))
    assert buf.dropped_samples == 2
    buf.add_frame(10, "f", 0.0)
    buf.add_sample("v", 11, np.zeros(3))             # the oldest (2) goes
    (r,) = buf.release(0.0)
    assert [s for s, _, _ in r.samples] == [3, 4] and buf.dropped_samples == 3


@settings(max_examples=examples(60), deadline=None)
@given(st.data())
def test_any_arrival_order_within_the_gate_gives_the_stamp_order_result(data):
    """Shuffle the arrivals (a frame may overtake samples, samples may overtake each other),
    as long as no sample comes after a velocity sample stamped past its frame: the frames
    and what is fed before each are those of the stamp-ordered stream."""
    items = _stream()
    expected = _flat(_feed(InputBuffer(max_wait_s=10.0), items))
    assert [s for s, _ in expected] == [33 * MS * f for f in range(1, 7)]
    # a random permutation that only swaps items whose stamps are within 4 ms, plus frames
    # arriving early (up to 30 ms before their stamp's samples)
    keys = []
    for kind, stamp, _ in items:
        jitter = data.draw(st.integers(0, 4 * MS)) if kind != "frame" else \
            -data.draw(st.integers(0, 30 * MS))
        keys.append(stamp + jitter)
    order = sorted(range(len(items)), key=lambda i: keys[i])
    shuffled = [items[i] for i in order]
    # the gate's one assumption: velocity arrives in stamp order on its key
    vel = [s for k, s, _ in shuffled if k == "v"]
    if vel != sorted(vel):
        shuffled = sorted(shuffled, key=lambda it: it[1] if it[0] == "v"
                          else keys[items.index(it)])
    buf = InputBuffer(max_wait_s=10.0)
    got = _flat(_feed(buf, shuffled))
    assert got == expected
    assert buf.late_samples == 0 and buf.timed_out == 0


def test_a_command_stamped_before_the_frame_goes_with_it_one_stamped_with_it_after_it():
    """The lockstep tick's order: velocity, GPS, frame, then the control task's command."""
    buf = InputBuffer(max_wait_s=1.0)
    buf.add_frame(10 * MS, "f", 0.0)
    for stamp in (9 * MS, 10 * MS):
        buf.add_sample("cmd", stamp, np.array([float(stamp), 0.0]))
        buf.add_sample("v", stamp, np.zeros(3))
    buf.add_sample("v", 11 * MS, np.zeros(3))
    (r,) = buf.release(0.0)
    assert [(s, k) for s, k, _ in r.samples] == [(9 * MS, "v"), (9 * MS, "cmd"), (10 * MS, "v")]
    buf.add_frame(20 * MS, "g", 0.0)
    buf.add_sample("v", 21 * MS, np.zeros(3))
    buf.add_sample("cmd", 20 * MS, np.zeros(2))
    (r,) = buf.release(0.0)
    assert [(s, k) for s, k, _ in r.samples][:2] == [(10 * MS, "cmd"), (11 * MS, "v")]
    assert buf.late_samples == 0


def test_while_commands_come_a_frame_waits_for_one_stamped_at_or_after_it():
    """Commands arrive on their own key: a frame whose velocity is complete still waits for the
    command stream to pass its stamp, unless that stream trails the telemetry by more than
    max_wait (a master that stopped): then it is not waited for."""
    buf = InputBuffer(max_wait_s=0.05)
    buf.add_sample("cmd", 5 * MS, np.zeros(2))
    buf.add_frame(10 * MS, "f", 0.0)
    buf.add_sample("v", 11 * MS, np.zeros(3))
    assert buf.release(0.01) == []
    buf.add_sample("cmd", 10 * MS, np.zeros(2))
    (r,) = buf.release(0.02)
    assert not r.timed_out
    buf.add_frame(40 * MS, "g", 0.03)
    buf.add_sample("v", 41 * MS, np.zeros(3))
    assert buf.release(0.04) == []              # the last command trails by 31 ms
    buf.add_sample("v", 61 * MS, np.zeros(3))   # the telemetry goes on, the commands stopped
    (r,) = buf.release(0.045)                   # 51 ms behind: not waited for
    assert not r.timed_out and r.message == "g"


def test_commands_trailing_the_telemetry_over_a_delayed_link_are_not_waited_for():
    """Over a link of 100 ms the newest command trails the newest velocity sample by more than
    max_wait: frames go as soon as their telemetry is in (not on time-out), and the commands
    are fed as they arrive, later."""
    buf = InputBuffer(max_wait_s=0.05)
    buf.add_sample("cmd", 0, np.zeros(2))
    buf.add_frame(100 * MS, "f", 0.1)
    buf.add_sample("v", 101 * MS, np.zeros(3))
    (r,) = buf.release(0.101)
    assert not r.timed_out and buf.timed_out == 0
    assert [k for _, k, _ in r.samples] == ["cmd"]          # v (101 ms) waits for the next


def test_only_a_sample_that_should_have_gone_with_a_released_frame_counts_as_late():
    buf = InputBuffer(max_wait_s=1.0)
    buf.add_frame(10 * MS, "f", 0.0)
    buf.add_sample("v", 11 * MS, np.zeros(3))
    assert len(buf.release(0.0)) == 1
    buf.add_sample("cmd", 10 * MS, np.zeros(2))   # goes after the frame: on time
    assert buf.late_samples == 0
    buf.add_sample("cmd", 10 * MS - 1, np.zeros(2))  # should have gone with it
    buf.add_sample("gps", 10 * MS, np.zeros(3))                      # so should this
    assert buf.late_samples == 2 and buf.late_by_kind == {"cmd": 1, "gps": 1}
